"""The lock-step handshake: the daemon's link holds sample k when its latest sample is k or newer."""
import time

from amrd.runtime.ports import NullNet
from hil.run.handshake import holds, wait_until_held


def test_daemon_holds_sample_k_when_its_latest_is_k_or_newer():
    net = NullNet()
    assert not holds(net, 1)  # nothing yet
    net.put_pose({"seq": 4})
    assert holds(net, 4) and not holds(net, 5)
    net.put_pose({"seq": 6})  # a newer sample superseded 5: 5 is held (with `==` it never would be)
    assert holds(net, 5)
    assert holds(net, 0, 0)  # nothing asked


def test_obstacles_are_judged_only_when_asked():
    net = NullNet()
    net.put_pose({"seq": 2})
    assert holds(net, 2, 0) and not holds(net, 2, 1)
    net.put_obstacles({"seq": 1})
    assert holds(net, 2, 1) and not holds(net, 3, 1)


def test_wait_until_held_is_bounded():
    net = NullNet()
    net.put_pose({"seq": 1})
    assert wait_until_held(net, 1, 0, timeout=1.0)
    t0 = time.monotonic()
    assert not wait_until_held(net, 2, 0, timeout=0.05)
    assert time.monotonic() - t0 < 1.0
