"""amr.dbc itself, generated C, bus load (cantools' command line on it: tests/system/test_dbc_tools.py)."""

import shutil
import subprocess
from pathlib import Path

import pytest

import firmware_protocol as fp
from firmware_protocol import busload, gen_c

PKG = Path(fp.__file__).resolve().parent
DBC = PKG / "amr.dbc"


def test_dbc_structure():
    db = fp.database()
    names = {m.name for m in db.messages}
    assert {"EStop", "Sync", "Reset_All"} <= names
    for k in range(1, fp.MAX_NODES + 1):
        assert {f"Command_{k}", f"Feedback_{k}", f"WheelFeedback_{k}", f"Heartbeat_{k}",
                f"Reset_{k}"} <= names
    assert all(not m.is_extended_frame and m.length <= 8 for m in db.messages)
    assert db.buses[0].baudrate == 1_000_000
    # every per-node copy is identical to node 1's, apart from its id, name and node
    for kind in ("Command", "Feedback", "WheelFeedback", "Heartbeat", "Reset"):
        ref = db.get_message_by_name(f"{kind}_1")
        for k in range(1, fp.MAX_NODES + 1):
            m = db.get_message_by_name(f"{kind}_{k}")
            assert m.frame_id == (ref.frame_id & ~fp.NODE_ID_MASK) | k
            assert m.length == ref.length and m.cycle_time == ref.cycle_time
            assert [(s.name, s.start, s.length, s.is_signed, s.scale, s.offset, s.minimum,
                     s.maximum, s.unit, s.choices) for s in m.signals] == \
                   [(s.name, s.start, s.length, s.is_signed, s.scale, s.offset, s.minimum,
                     s.maximum, s.unit, s.choices) for s in ref.signals]
    # every message and signal is documented, and the signal range fits its raw bits
    for m in db.messages:
        assert m.comment
        for s in m.signals:
            assert s.comment, (m.name, s.name)
            lo_raw = -(1 << (s.length - 1)) if s.is_signed else 0
            hi_raw = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            assert lo_raw * s.scale + s.offset <= s.minimum + 1e-12
            assert s.maximum <= hi_raw * s.scale + s.offset + 1e-12
    # python enums match the DBC value tables / bit positions
    fb = db.get_message_by_name("Feedback_1")
    assert {v: str(n) for v, n in fb.get_signal_by_name("Pitch").choices.items()} == \
        {p.value: p.name for p in fp.PitchState}
    hb = db.get_message_by_name("Heartbeat_1")
    assert {v: str(n) for v, n in hb.get_signal_by_name("State").choices.items()} == \
        {s.value: s.name for s in fp.NodeState}
    assert {v: str(n) for v, n in hb.get_signal_by_name("ErrorCode").choices.items()} == \
        {e.value: e.name for e in fp.ErrorCode}
    for f, name in fp.FAULT_SIGNALS.items():
        assert fb.get_signal_by_name(name).start == 32 + int(f).bit_length() - 1
    assert db.dbc.attributes["ProtocolVersion"].value == fp.PROTOCOL_VERSION


def test_generated_c_is_up_to_date():
    for name, text in gen_c.generate_files().items():
        assert (PKG / name).read_text(encoding="utf-8") == text, \
            f"{name} is stale: run python -m firmware_protocol.gen_c"


C_TEST = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "amr_protocol.h"
int main(int argc, char **argv) {
    uint8_t buf[8];
    struct amr_command_t c;
    struct amr_feedback_t f;
    (void)argc;
    memset(&c, 0, sizeof(c));
    c.yaw_rate = amr_command_yaw_rate_encode(atof(argv[1]));
    c.wheel_rate0 = amr_command_wheel_rate0_encode(atof(argv[2]));
    c.wheel_rate1 = amr_command_wheel_rate1_encode(atof(argv[3]));
    c.enable = 1; c.lift = 1; c.counter = (uint8_t)atoi(argv[4]);
    if (amr_command_pack(buf, &c, sizeof(buf)) != (int)AMR_COMMAND_LENGTH) return 2;
    for (int i = 0; i < (int)AMR_COMMAND_LENGTH; i++) printf("%02x", buf[i]);
    printf(" %x", (unsigned)AMR_FRAME_ID(AMR_COMMAND_FRAME_ID, 3));
    for (int i = 0; i < 8; i++) { unsigned v; sscanf(argv[5] + 2 * i, "%2x", &v); buf[i] = (uint8_t)v; }
    if (amr_feedback_unpack(&f, buf, 8) != 0) return 3;
    printf(" %.6f %u %u\n", amr_feedback_yaw_decode(f.yaw), (unsigned)f.fault_e_stop, (unsigned)f.pitch);
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_generated_c_compiles_and_matches_python(tmp_path):
    src = tmp_path / "t.c"
    src.write_text(C_TEST)
    exe = tmp_path / "t"
    r = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{PKG}",
                        str(src), str(PKG / "amr.c"), "-lm", "-o", str(exe)],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    fb = fp.encode(fp.Feedback(3, -1.2345, 0.0, fp.PitchState.LIFTED, fp.Fault.ESTOP, 0))[1]
    for yaw, w0, w1, ctr in [(0.5, 1.5, -2.0, 7), (-5.9999, 59.99, -0.0131, 255), (1.23456, 0, 0, 0)]:
        r = subprocess.run([str(exe), repr(yaw), repr(w0), repr(w1), str(ctr), fb.hex()],
                           capture_output=True, text=True, timeout=30, check=True)
        data_hex, arb, yaw_c, estop, pitch = r.stdout.split()
        arb_py, data_py = fp.encode(fp.Command(3, yaw, (w0, w1), True, True, ctr))
        assert data_hex == data_py.hex() and int(arb, 16) == arb_py
        assert float(yaw_c) == pytest.approx(-1.2345, abs=1e-6)
        assert (int(estop), int(pitch)) == (1, fp.PitchState.LIFTED)


def test_bus_load_from_dbc():
    b = busload.bus_load(8, 100)
    # 1 Sync + 8 x (Command, Feedback, WheelFeedback), all 8-byte frames but Sync (2 bytes)
    assert b.frames_per_tick == 25
    assert busload.frame_bits_worst_case(8) == 135 and busload.frame_bits_worst_case(2) == 75
    assert busload.frame_bits_worst_case(0, extended=True) == 80  # 67 + 13 stuff bits
    assert b.bits_per_tick == 24 * 135 + 75 == 3315
    assert b.fixed_frames_per_s == pytest.approx(8 * 10 + 10)  # heartbeats + e-stop repeats
    assert b.load == pytest.approx((3315 * 100 + 8 * 10 * 135 + 10 * 65) / 1e6)
    assert b.load < 0.5
    rate = b.max_rate_hz(0.5)
    assert busload.bus_load(8, rate).load == pytest.approx(0.5)
    assert 140 < rate < 150
    # the README states these figures
    readme = (PKG / "README.md").read_text(encoding="utf-8")
    assert f"{b.bits_per_tick} bits" in readme and f"{100 * b.load:.1f} %" in readme
    assert f"{rate:.1f} Hz" in readme
