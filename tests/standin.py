"""The daemon's test stand-ins, from amrd.testing (shared with the bench and the adversary scripts)."""
from amrd.testing.buses import virtual_channel  # noqa: F401
from amrd.testing.lockstep import LockStep, pose_doc, standin_build  # noqa: F401
from amrd.testing.lockstep import standin_build as test_build  # noqa: F401
from amrd.testing.standin import StandInPlant  # noqa: F401
