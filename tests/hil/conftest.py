"""Lock-step runs that tests of several modules take alike, run once per pytest process (each pytest-xdist
worker is one). A test that takes a run of `paper_runs` carries `pytest.mark.xdist_group(GROUP)` with the
group named below for that run, so that `--dist loadgroup` gives every test of one run to one worker, which runs
it once:
  "paper_runs"        paper_runs("smooth"), paper_runs("previous")   (the default plant)
  "paper_ideal_runs"  paper_runs(..., "ideal")
"""
import pytest


@pytest.fixture(scope="session")
def paper_runs():
    """paper_runs(controller, preset="xm430") -> (HilRun, metrics) of the paper scenario in lock-step: on the
    default plant, or (`preset="ideal"`) on ideal servos and the lever rule; each run once per process."""
    pytest.importorskip("pymunk")
    from hil.run.runner import HilRun, RunOptions
    from hil.run.scenario import load_scenario
    from hil.world.plant import PlantParams

    runs = {}

    def get(controller: str, preset: str = "xm430"):
        if preset not in ("xm430", "ideal"):
            raise ValueError(f"paper_runs: preset {preset!r}, expected 'xm430' or 'ideal'")
        if (controller, preset) not in runs:
            sc = load_scenario("paper")
            if preset == "ideal":
                sc.plant = PlantParams.ideal()
            run = HilRun(sc, RunOptions(controller=controller, progress=False))
            runs[controller, preset] = (run, run.run())
        return runs[controller, preset]

    return get
