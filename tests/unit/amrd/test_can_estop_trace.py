"""CanLink's e-stop repetition (the contract's 100 ms, not every tick) and the CAN trace's direction and
channel (transmitted frames are `T`/`Tx`, the channel is the bus's)."""
import can
import pytest

import firmware_protocol as fp
from amrd.io.can.link import CanLink
from amrd.testing.buses import command as cmd, drain, opened_link
from amrd.testing.lockstep import standin_build as make_build


def estops(frames):
    return [m for m in frames if m.arbitration_id == fp.ESTOP_ID]


@pytest.fixture
def pair():
    b = make_build()
    with opened_link(b, "amr-test-estop") as (link, peer):
        yield b, link, peer


def test_estop_repeats_every_100ms_not_every_tick(pair):
    b, link, peer = pair
    assert fp.ESTOP_REPEAT_S == pytest.approx(0.1)
    dt = 1.0 / b.rate_hz
    sent_at = []
    for k in range(int(round(1.0 / dt)) + 1):  # one second of ticks in ESTOP
        link.estop(k * dt)
        if estops(drain(peer)):
            sent_at.append(k * dt)
    assert len(sent_at) == 11  # t = 0, 0.1, ..., 1.0
    gaps = [b2 - a for a, b2 in zip(sent_at, sent_at[1:])]
    assert all(g == pytest.approx(fp.ESTOP_REPEAT_S, abs=dt / 2) for g in gaps)
    link.estop(1.0 + dt)
    assert not estops(drain(peer))


def test_estop_after_a_reset_goes_out_at_once(pair):
    b, link, peer = pair
    link.estop(0.0)
    link.reset(0.02)
    drain(peer)
    link.estop(0.03)  # a new e-stop 30 ms after the reset: not held back by the repeat period
    frames = estops(drain(peer))
    assert len(frames) == 1 and fp.from_can_message(frames[0]).active is True


def test_estop_is_asserted_on_the_first_call(pair):
    b, link, peer = pair
    link.estop(123.456)
    frames = estops(drain(peer))
    assert len(frames) == 1 and fp.from_can_message(frames[0]).active is True


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_trace_marks_transmitted_frames_and_names_the_channel(tmp_path, suffix):
    b = make_build()
    ch = "amr-trace-can3"
    mine, peer = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    path = tmp_path / f"trace{suffix}"
    link = CanLink(b, bus=mine, trace=str(path))
    link.open(0.0)
    link.write(cmd(b), 0, 0.0)
    arb, data = fp.encode(fp.Heartbeat(1, fp.NodeState.OPERATIONAL, 0, fp.PROTOCOL_VERSION))
    peer.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    link.read(0.0)
    link.close()
    mine.shutdown()
    peer.shutdown()
    msgs = list(can.LogReader(str(path)))
    assert len(msgs) == b.n + 2
    tx = [m for m in msgs if m.arbitration_id != arb]
    rx = [m for m in msgs if m.arbitration_id == arb]
    assert len(tx) == b.n + 1 and all(not m.is_rx for m in tx)
    assert len(rx) == 1 and rx[0].is_rx
    assert fp.SYNC_ID in {m.arbitration_id for m in tx}
    if suffix == ".blf":  # binary: no text to read
        return
    text = path.read_text()
    assert "vcan0" not in text
    if suffix == ".log":  # candump names the interface as is
        assert {str(m.channel) for m in msgs} == {b.can.channel}  # an in-process virtual bus: the build's name
        assert text.count(" T\n") == b.n + 1 and text.count(" R\n") == 1
    else:  # Vector ASC numbers channels; the direction column says Tx / Rx
        assert sum(" Tx " in ln for ln in text.splitlines()) == b.n + 1
        assert sum(" Rx " in ln for ln in text.splitlines()) == 1


def test_trace_channel_of_a_bus_without_a_name_is_the_configured_one():
    from amrd.io.can.trace import channel_name as _channel_name

    class Anonymous:
        channel = None

    assert _channel_name(Anonymous(), "can1") == "can1"
    bus = can.Bus(interface="virtual", channel="x7")
    try:
        assert _channel_name(bus, "can1") == "can1"  # an in-process channel: the configured name, stable
    finally:
        bus.shutdown()
