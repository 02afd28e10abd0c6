"""Protocol version 2 (CAN FD): amr_fd.dbc, codec_fd round trips, generated C, node state machine,
bus load."""

import json
import math
import shutil
import subprocess
from pathlib import Path

import can
import pytest
from hypothesis import given, settings, strategies as st

import firmware_protocol as fp
from amrd.testing.inprocess import run_main
from firmware_protocol import busload, codec_fd as fd, gen_c

PKG = Path(fp.__file__).resolve().parent

SP = fp.Setpoint
EXAMPLES = [
    fp.SyncCommand(0, ()),
    fp.SyncCommand(65535, tuple(SP(-6.0 + k, (60.0 - k, -60.0 + k), bool(k % 2), bool(k % 3)) for k in range(8))),
    fp.CommandHigh(255, (SP(0.5, (1.0, -1.0), True, True),) * 8),
    fp.FeedbackFD(1, -math.pi, 6.5534, fp.PitchState.LIFTING, fp.Fault.ESTOP | fp.Fault.RANGE, 9, (0.0, 3.0),
                  (65.534, -65.536)),
    fp.FeedbackFD(16, 0.25, -6.5536, fp.PitchState.GROUNDING, fp.ALL_FAULTS, 0),
    fp.Heartbeat(16, fp.NodeState.OPERATIONAL, 0, fd.PROTOCOL_VERSION, 2, 5, 1, 2, 3),
    fp.EStop(True), fp.Reset(0), fp.Reset(16, fp.ResetAction.REBOOT),
]


def _padded(msg):
    """What decode returns for msg: set-point tuples padded to 8 disabled zero slots."""
    if isinstance(msg, (fp.SyncCommand, fp.CommandHigh)):
        sps = tuple(msg.setpoints) + (SP(),) * (8 - len(msg.setpoints))
        return type(msg)(msg.tick if isinstance(msg, fp.SyncCommand) else msg.counter, sps)
    return msg


# ------------------------------------------------------------------ DBC

def test_fd_dbc_structure_and_consistency_with_protocol_1():
    db = fd.database()
    v1 = fp.database()
    assert all(m.is_fd and not m.is_extended_frame for m in db.messages)
    assert all(m.length in busload.FD_PAYLOADS for m in db.messages)
    assert db.dbc.attributes["BusType"].value == "CAN FD"
    assert (fd.DEFAULT_BITRATE, fd.DATA_BITRATE) == (1_000_000, 5_000_000)
    assert fd.PROTOCOL_VERSION == 2 != fp.PROTOCOL_VERSION and fd.MAX_NODES == 16
    assert all(m.dbc.attributes["CANFD_BRS"].value == 1 for m in db.messages)  # bit-rate switching
    assert fd.ESTOP_ID < fd.SYNC_ID < fd.COMMAND_HIGH_ID < fd.FEEDBACK_BASE < fd.RESET_BASE < fd.HEARTBEAT_BASE
    for k in range(1, 17):
        for kind, base in (("Feedback", fd.FEEDBACK_BASE), ("Heartbeat", fd.HEARTBEAT_BASE), ("Reset", fd.RESET_BASE)):
            assert fd.frame_id(kind, k) == base | k and fd.frame_kind(base | k) == (kind, k)
            ref, m = db.get_message_by_name(f"{kind}_1"), db.get_message_by_name(f"{kind}_{k}")
            assert [(s.name, s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum) for s in m.signals] == \
                   [(s.name, s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum) for s in ref.signals]
    # Feedback = protocol 1 Feedback (bytes 0-7) + WheelFeedback (bytes 8-15), signal for signal
    fb = {s.name: s for s in db.get_message_by_name("Feedback_1").signals}
    for src, shift in (("Feedback_1", 0), ("WheelFeedback_1", 64)):
        for s in v1.get_message_by_name(src).signals:
            t = fb[s.name]
            assert (t.start, t.length, t.is_signed, t.scale, t.minimum, t.maximum, t.choices) == \
                   (s.start + shift, s.length, s.is_signed, s.scale, s.minimum, s.maximum, s.choices), s.name
    # every set-point slot = protocol 1 Command without Counter; slots are 56 bits apart, none overlap
    cmd = {s.name: s for s in v1.get_message_by_name("Command_1").signals}
    for fid, nodes in ((fd.SYNC_ID, fd.SYNC_NODES), (fd.COMMAND_HIGH_ID, fd.HIGH_NODES)):
        m = db.get_message_by_frame_id(fid)
        used = set()
        for s in m.signals:
            bits = set(range(s.start, s.start + s.length))
            assert not bits & used, s.name
            used |= bits
        for i, k in enumerate(nodes):
            _, names = fd.slot_signals(k)
            for field, name in names.items():
                s, c = m.get_signal_by_name(name), cmd[field]
                assert (s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum) == \
                       (c.start + 16 + 56 * i, c.length, c.is_signed, c.scale, c.minimum, c.maximum)
    assert fd.SYNC_NODES == tuple(range(1, 9)) and fd.HIGH_NODES == tuple(range(9, 17))
    for m in db.messages:
        assert m.comment and all(s.comment for s in m.signals), m.name
    hb = db.get_message_by_name("Heartbeat_1")
    assert {v: str(n) for v, n in hb.get_signal_by_name("ErrorCode").choices.items()} == \
        {e.value: e.name for e in fp.ErrorCode}


# ------------------------------------------------------------------ codec

@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_fd_round_trip_every_message(msg):
    arb, data = fd.encode(msg)
    assert (arb, data) == fd.encode_dbc(msg)  # the fast path is cantools + amr_fd.dbc, byte for byte
    back = fd.decode(arb, data)
    assert back == fd.decode_dbc(arb, data)
    if not isinstance(msg, fp.FeedbackFD):  # Feedback's wheel angles are quantised on encode (wrap)
        assert back == _padded(msg)
    assert fd.encode(back) == (arb, data)
    m = fd.to_can_message(msg)
    assert m.is_fd and m.bitrate_switch and not m.is_extended_id and m.dlc == len(data)
    assert fd.from_can_message(m) == back


def test_fd_feedback_values_and_wrap():
    b = fd.decode(*fd.encode(fp.FeedbackFD(5, 1.2345, -0.5, fp.PitchState.LIFTED, fp.Fault.ENCODER, 77,
                                           (2 * math.pi + 0.1, -0.1), (10.0, -20.0))))
    assert b.node == 5 and b.counter == 77 and b.faults == fp.Fault.ENCODER and b.pitch is fp.PitchState.LIFTED
    assert abs(b.yaw - 1.2345) <= 1e-4 and abs(b.wheel_angle[0] - 0.1) < 1e-4
    assert abs(b.wheel_angle[1] - (2 * math.pi - 0.1)) < 1e-4 and b.wheel_rate == (10.0, -20.0)


def test_fd_encode_tick_sends_command_high_first_only_for_nodes_above_8():
    low = fd.encode_tick(7, {1: SP(0.5), 8: SP(-0.5)})
    assert [a for a, _ in low] == [fd.SYNC_ID]
    both = fd.encode_tick(300, {3: SP(1.0, (2.0, 0.0), False, True), 12: SP(-1.0, (0.0, 0.0), True, True)})
    assert [a for a, _ in both] == [fd.COMMAND_HIGH_ID, fd.SYNC_ID]
    high, sync = fd.decode(*both[0]), fd.decode(*both[1])
    assert high.counter == 300 & 0xFF and sync.tick == 300
    assert high.setpoints[12 - 9] == SP(-1.0, (0.0, 0.0), True, True) and sync.setpoints[3 - 1].enable
    assert not sync.setpoints[0].enable and high.setpoints[0] == SP()


def test_fd_codec_errors_are_protocol_errors():
    with pytest.raises(fp.ProtocolError) as e:
        fd.encode(fp.SyncCommand(1, (SP(7.0),)))
    assert e.value.kind == "range" and e.value.signal == "YawRate_1"
    with pytest.raises(fp.ProtocolError):
        fd.encode(fp.SyncCommand(1, (SP(),) * 9))
    with pytest.raises(fp.ProtocolError):
        fd.encode(fp.SyncCommand(1, ("fast",)))
    with pytest.raises(fp.ProtocolError):
        fd.encode(fp.FeedbackFD(17, 0, 0, 0, 0, 0))
    with pytest.raises(fp.ProtocolError) as e:
        fd.decode(fd.SYNC_ID, bytes(8))
    assert e.value.kind == "length"
    with pytest.raises(fp.ProtocolError):
        fd.decode(fp.frame_id("WheelFeedback", 1), bytes(8))  # a protocol-1 id is not protocol 2
    with pytest.raises(fp.ProtocolError):
        fd.from_can_message(can.Message(arbitration_id=1, is_extended_id=True, data=b"\0"))
    # a classic frame whose length fits decodes (a classic e-stop button on the FD bus still stops)
    assert fd.from_can_message(can.Message(arbitration_id=0, is_extended_id=False, data=b"\x01")) == fp.EStop(True)
    with pytest.raises(ValueError):
        fp.protocol(3)
    assert fp.protocol(2) is fd and fp.protocol(1).PROTOCOL_VERSION == 1


f_rate = st.floats(-60.0, 60.0, allow_nan=False)
f_yaw = st.floats(-6.0, 6.0, allow_nan=False)
setpoints = st.builds(SP, f_yaw, st.tuples(f_rate, f_rate), st.booleans(), st.booleans())


@settings(max_examples=60, deadline=None)
@given(tick=st.integers(0, 65535), sps=st.lists(setpoints, min_size=0, max_size=8))
def test_fd_sync_command_fast_path_equals_cantools(tick, sps):
    msg = fp.SyncCommand(tick, tuple(sps))
    arb, data = fd.encode(msg)
    assert (arb, data) == fd.encode_dbc(msg)
    back = fd.decode(arb, data)
    assert back == fd.decode_dbc(arb, data) and back.tick == tick
    for a, b in zip(sps, back.setpoints):
        assert abs(a.yaw_rate - b.yaw_rate) <= 1e-4 + 1e-12 and a.enable == b.enable and a.lift == b.lift


# ------------------------------------------------------------------ generated C

def test_generated_fd_c_is_up_to_date():
    files = gen_c.generate_files()
    assert {"amr_fd.h", "amr_fd.c", "amr_fd_protocol.h"} <= set(files)
    for name, text in files.items():
        assert (PKG / name).read_text(encoding="utf-8") == text, f"{name} is stale: run python -m firmware_protocol.gen_c"
    h = files["amr_fd_protocol.h"]
    assert "#define AMR_FD_PROTOCOL_VERSION (2u)" in h and "#define AMR_FD_DATA_BITRATE (5000000u)" in h


C_TEST = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "amr_fd_protocol.h"
int main(int argc, char **argv) {
    uint8_t buf[64];
    struct amr_fd_sync_command_t s;
    struct amr_fd_feedback_t f;
    (void)argc;
    memset(&s, 0, sizeof(s));
    s.tick = (uint16_t)atoi(argv[1]);
    s.yaw_rate_3 = amr_fd_sync_command_yaw_rate_3_encode(atof(argv[2]));
    s.wheel_rate1_3 = amr_fd_sync_command_wheel_rate1_3_encode(atof(argv[3]));
    s.enable_3 = 1; s.lift_8 = 1;
    if (amr_fd_sync_command_pack(buf, &s, sizeof(buf)) != (int)AMR_FD_SYNC_COMMAND_LENGTH) return 2;
    for (int i = 0; i < (int)AMR_FD_SYNC_COMMAND_LENGTH; i++) printf("%02x", buf[i]);
    printf(" %x", (unsigned)AMR_FD_FRAME_ID(AMR_FD_FEEDBACK_FRAME_ID, 16));
    for (int i = 0; i < 16; i++) { unsigned v; sscanf(argv[4] + 2 * i, "%2x", &v); buf[i] = (uint8_t)v; }
    if (amr_fd_feedback_unpack(&f, buf, 16) != 0) return 3;
    printf(" %.6f %.4f %u\n", amr_fd_feedback_yaw_decode(f.yaw), amr_fd_feedback_wheel_rate1_decode(f.wheel_rate1),
           (unsigned)f.fault_e_stop);
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_generated_fd_c_compiles_and_matches_python(tmp_path):
    src = tmp_path / "t.c"
    src.write_text(C_TEST)
    exe = tmp_path / "t"
    r = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{PKG}", str(src),
                        str(PKG / "amr_fd.c"), "-lm", "-o", str(exe)], capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr
    fb = fd.encode(fp.FeedbackFD(16, -1.2345, 0.0, fp.PitchState.LIFTED, fp.Fault.ESTOP, 0, (0, 0), (0.0, -12.5)))[1]
    for tick, yaw, w1 in [(7, 0.5, -2.0), (65535, -5.9999, 59.99)]:
        r = subprocess.run([str(exe), str(tick), repr(yaw), repr(w1), fb.hex()], capture_output=True, text=True,
                           timeout=30, check=True)
        data_hex, arb, yaw_c, w1_c, estop = r.stdout.split()
        sps = [SP()] * 8
        sps[2] = SP(yaw, (0.0, w1), False, True)
        sps[7] = SP(0.0, (0.0, 0.0), True, False)
        assert data_hex == fd.encode(fp.SyncCommand(tick, tuple(sps)))[1].hex()
        assert int(arb, 16) == fd.frame_id("Feedback", 16)
        assert float(yaw_c) == pytest.approx(-1.2345, abs=1e-6) and float(w1_c) == -12.5 and estop == "1"


# ------------------------------------------------------------------ node state machine (protocol 2)

def _tick(nodes, tick, setpoints, now=None):
    out = []
    for arb, data in fd.encode_tick(tick, setpoints):
        for n in nodes:
            out += n.handle(arb, data, now)
    return out


def test_fd_nodes_low_and_high_slots_follow_their_setpoints():
    lo, hi = fp.NodeStateMachine(3, 2, protocol=2), fp.NodeStateMachine(12, 1, protocol=2)
    nodes = [lo, hi]
    assert fd.decode(*lo.heartbeat_frame()).protocol_version == 2
    _tick(nodes, 0, {})  # first SYNC: BOOT -> PRE_OPERATIONAL
    assert lo.state is hi.state is fp.NodeState.PRE_OPERATIONAL
    sp_lo, sp_hi = SP(0.5, (1.0, -1.0), True, True), SP(-0.25, (2.0, 0.0), False, True)
    hb = _tick(nodes, 1, {3: sp_lo, 12: sp_hi})
    assert lo.state is hi.state is fp.NodeState.OPERATIONAL
    assert {fd.decode(*f).node for f in hb} == {3, 12}  # state-change heartbeats
    assert lo.actuators == fp.Actuators(0.5, (1.0, -1.0), True, True)  # applied by the SyncCommand itself
    assert hi.actuators == fp.Actuators(-0.25, (2.0, 0.0), False, True)  # CommandHigh, applied at the Sync
    fb = lo.feedback_frames(0.1, 0.2, (1.0, 2.0), (3.0, 4.0), fp.PitchState.LIFTING)
    assert len(fb) == 1  # one Feedback frame carries joint, wheels and faults
    msg = fd.decode(*fb[0])
    assert isinstance(msg, fp.FeedbackFD) and msg.node == 3 and msg.counter == 1 and msg.wheel_rate == (3.0, 4.0)
    assert fd.decode(*hi.feedback_frames(0.0, 0.0, (0.5, 9.0), (1.0, 9.0))[0]).wheel_rate == (1.0, 0.0)
    # node 3 never sees node 12's slot and vice versa: stats count set-points only for their own node
    assert lo.stats.accepted == 1 and hi.stats.accepted == 1


def test_fd_node_rejects_its_out_of_range_slot_and_times_out():
    n = fp.NodeStateMachine(2, 2, timeout_ticks=3, protocol=2)
    _tick([n], 0, {})
    _tick([n], 1, {2: SP(1.0, (0.0, 0.0), False, True)})
    assert n.state is fp.NodeState.OPERATIONAL
    def bad(t):  # node 2's YawRate raw 32767 (6.55 rad/s > 6): its slot starts at byte 2 + 7
        arb, data = fd.encode(fp.SyncCommand(t, (SP(), SP(1.0, (0.0, 0.0), False, True))))
        data = bytearray(data)
        data[9:11] = (32767).to_bytes(2, "little")
        return arb, bytes(data)

    n.handle(*bad(2))
    assert n.stats.rejected == 1 and n.faults & fp.Fault.RANGE and n.error_code == fp.ErrorCode.YAW_RATE_RANGE
    assert n.state is fp.NodeState.OPERATIONAL  # one rejected tick: still within the timeout
    n.handle(*bad(3))
    n.handle(*bad(4))  # 3 SYNCs without a valid set-point
    assert n.state is fp.NodeState.FAULT and n.faults & fp.Fault.COMMAND_TIMEOUT
    assert n.actuators == fp.Actuators()


def test_fd_node_wrong_length_and_estop():
    n = fp.NodeStateMachine(9, 0, protocol=2)
    _tick([n], 0, {})
    n.handle(fd.COMMAND_HIGH_ID, bytes(8))
    assert n.stats.bad_frames == 1 and n.faults & fp.Fault.BAD_FRAME
    n.handle(fd.SYNC_ID, bytes(10))  # a short SyncCommand is no SYNC
    assert n.stats.bad_frames == 2 and n._last_tick == 0
    _tick([n], 1, {9: SP(0.1, (0.0, 0.0), False, True)})
    assert n.state is fp.NodeState.OPERATIONAL
    n.handle(*fd.encode(fp.EStop(True)))
    assert n.state is fp.NodeState.ESTOP and n.actuators == fp.Actuators()
    # a wheel the node lacks must be 0 in its slot
    m = fp.NodeStateMachine(10, 0, protocol=2)
    _tick([m], 0, {})
    _tick([m], 1, {10: SP(0.0, (1.0, 0.0), False, True)})
    assert m.state is fp.NodeState.PRE_OPERATIONAL and m.error_code == fp.ErrorCode.WHEEL_NOT_FITTED


def test_fd_node_counts_lost_sync_commands_as_gaps():
    n = fp.NodeStateMachine(1, 2, protocol=2)
    _tick([n], 10, {1: SP(0.0, (0.0, 0.0), False, True)})
    _tick([n], 11, {1: SP(0.0, (0.0, 0.0), False, True)})
    _tick([n], 14, {1: SP(0.0, (0.0, 0.0), False, True)})  # ticks 12, 13 lost
    assert n.stats.sync_gaps == 2 and n.stats.gaps == 2
    assert n.faults & fp.Fault.SYNC_GAP and n.faults & fp.Fault.COUNTER_GAP


def test_fd_node_arguments():
    with pytest.raises(ValueError):
        fp.NodeStateMachine(17, 0, protocol=2)
    with pytest.raises(ValueError):
        fp.NodeStateMachine(16, 0, protocol=1)
    with pytest.raises(ValueError):
        fp.NodeStateMachine(1, 0, protocol=3)
    assert fp.NodeStateMachine(16, 0, protocol=2).protocol == 2


# ------------------------------------------------------------------ bus load

def test_fd_frame_bits_formula():
    assert busload.fd_frame_bits_worst_case(64) == (34, 678)
    assert busload.fd_frame_bits_worst_case(16) == (34, 193)
    assert busload.fd_frame_bits_nominal(16) == (30, 160)
    with pytest.raises(ValueError):
        busload.fd_frame_bits_worst_case(9)


def test_fd_bus_load_from_dbc():
    b8 = busload.bus_load(8, 1000, fd=True)
    assert b8.frames_per_tick == 9  # SyncCommand + 8 Feedback: no CommandHigh for 8 nodes
    t_tick = (34 + 8 * 34) / 1e6 + (678 + 8 * 193) / 5e6
    assert b8.tick_burst_s == pytest.approx(t_tick)
    fixed = 8 * 10 * (34 / 1e6 + 113 / 5e6) + 10 * (34 / 1e6 + 43 / 5e6)  # heartbeats, e-stop repeats
    assert b8.load == pytest.approx(t_tick * 1000 + fixed)
    b16 = busload.bus_load(16, 500, fd=True)
    assert b16.frames_per_tick == 18  # + CommandHigh for nodes 9-16
    # CAN FD lifts the 50 % ceiling of 8 nodes from ~147 Hz (classic) above 600 Hz
    assert busload.bus_load(8).max_rate_hz() < 150 < 600 < b8.max_rate_hz()
    assert busload.bus_load(8, b8.max_rate_hz(), fd=True).load == pytest.approx(0.5)
    # a faster data phase lowers the load; the arbitration phase alone bounds it from below
    assert busload.bus_load(16, 500, fd=True, data_bitrate=8_000_000).load < b16.load
    assert b16.load > 18 * 34e-6 * 500


def test_busload_cli_json_and_errors():
    def run(*args):  # the command line in this process, as `python -m firmware_protocol.busload` runs it
        return run_main(busload.main, args)

    r = run("16", "500", "--fd", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    b = busload.bus_load(16, 500, fd=True)
    assert d["load"] == pytest.approx(b.load) and d["max_rate_hz_at_50pct"] == pytest.approx(b.max_rate_hz(0.5))
    assert d["protocol"] == 2 and d["data_bitrate"] == 5_000_000 and not d["exceeds_node_ids"]
    d1 = json.loads(run("8", "100", "--json").stdout)
    assert d1["protocol"] == 1 and d1["load"] == pytest.approx(busload.bus_load(8, 100).load)
    for bad in (("17",), ("8", "--data-bitrate", "8000000"), ("eight",)):
        r = run(*bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr and "error:" in r.stderr.splitlines()[-1]


def test_bus_load_table_in_readme_and_performance_doc():
    table = busload.table()
    for doc in (PKG / "README.md", PKG.parent / "docs" / "performance.md"):
        assert table in doc.read_text(encoding="utf-8"), f"{doc.name}: paste `python -m firmware_protocol.busload --table`"
