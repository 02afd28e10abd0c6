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


def test_standin_plant_process_answers_a_sync_command_over_the_cross_process_bus():
    """amrd bench's plant in its own process on the cross-process stand-in bus (amrd.testing.socketbus): its
    nodes' heartbeats arrive, and a SyncCommand gets every node's 16-byte FD Feedback back."""
    import time

    import can

    import firmware_protocol as fp
    from amrd.bench.loop import _rig_build
    from amrd.bench.support import PlantProcess, plant_bus

    b, _, _ = _rig_build(100, "bench-plant-test", 7447, fd=True)
    bus, end = plant_bus("bench-plant-test")
    plant = PlantProcess(b, end, zenoh_port=0, seconds=30.0)

    def frames(base, n, timeout_s):
        got, end = [], time.monotonic() + timeout_s
        while len(got) < n and time.monotonic() < end:
            m = bus.recv(timeout=0.2)
            if m is not None and m.arbitration_id & ~fp.NODE_ID_MASK == base:
                got.append(m)
        return got

    try:
        plant.wait_ready(bus, timeout_s=20.0)
        assert len(frames(fp.HEARTBEAT_BASE, b.n, 5.0)) == b.n
        arb, data = fp.codec_fd.encode(fp.SyncCommand(1, ()))
        bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=True, bitrate_switch=True))
        fb = frames(fp.FEEDBACK_BASE, b.n, 5.0)
        assert len(fb) == b.n and all(m.is_fd and m.bitrate_switch and len(m.data) == 16 for m in fb)
    finally:
        plant.close()
        bus.shutdown()
