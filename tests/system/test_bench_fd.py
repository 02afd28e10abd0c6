"""`amrd bench --can-fd`: the loop part's stand-in nodes speak protocol 2 (CAN FD) with the daemon."""
from __future__ import annotations

import numpy as np

from amrd.testing.lockstep import LockStep, standin_build


def test_standin_plant_on_can_fd_drives_the_daemon_running_with_one_frame_per_tick():
    rig = LockStep(standin_build(can={"fd": True}))
    try:
        assert rig.plant.fd and all(n.protocol == 2 for n in rig.plant.nodes)
        rig.step(5)
        assert rig.cmd("trajectory", {"type": "paper"})["ok"]
        assert rig.cmd("start")["ok"]
        rig.step(2)
        f0, s0, w0 = rig.plant.frames_in, rig.plant.syncs, rig.plant.w.copy()
        rig.step(100)
        assert rig.d.state == "RUNNING", (rig.d.stop_reason, rig.d.fault_reason, rig.d.faults)
        assert rig.plant.syncs - s0 == 100
        assert rig.plant.frames_in - f0 == 100  # the SyncCommand alone: Sync and the 8 set-points
        assert np.linalg.norm(rig.plant.w[:2] - w0[:2]) > 1e-3  # the commands moved the head
    finally:
        rig.close()


def test_bench_rig_build_and_cli_select_can_fd():
    from amrd.bench.loop import _rig_build
    from amrd.cli.main import build_parser

    b, _, _ = _rig_build(100, "bench-fd-test", 7447, fd=True)
    assert b.can.fd and b.can.interface == "virtual"
    assert not _rig_build(100, "bench-classic-test", 7447)[0].can.fd
    args = build_parser().parse_args(["bench", "--only-loop", "--json", "--can-fd"])
    assert args.can_fd and args.only_loop
