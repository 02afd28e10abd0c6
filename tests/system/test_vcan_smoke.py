"""Smoke tests for the real SocketCAN path on a ``vcan0`` interface.

These run only when selected with ``-m vcan`` (``pyproject.toml``'s addopts
deselect them by default).  On a kernel without CAN support they are run
inside a virtme-ng guest by ``scripts/vcan/run-in-guest.sh``; anywhere else
they skip unless ``vcan0`` exists.

The guest is a software-emulated VM (no KVM), where Python is 10-100x slower
than on the host, so every wait here is bounded by a generous deadline rather
than a tight one.
"""

from __future__ import annotations

import os
import socket
import time

import pytest

can = pytest.importorskip("can")

pytestmark = pytest.mark.vcan

CHANNEL = os.environ.get("AMRD_VCAN_CHANNEL", "vcan0")
RECV_TIMEOUT_S = 10.0  # upper bound for one expected frame (slow emulated guest)
QUIET_S = 0.5  # how long "nothing else arrives" is checked for


def _vcan_skip_reason() -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (not Linux?)"
    if not os.path.exists(f"/sys/class/net/{CHANNEL}"):
        return (
            f"no {CHANNEL} interface on this kernel; run the vcan suite via "
            "scripts/vcan/run-in-guest.sh (boots a CAN-capable kernel) or create it with "
            f"'modprobe vcan; ip link add {CHANNEL} type vcan; ip link set up {CHANNEL}'"
        )
    try:
        with open(f"/sys/class/net/{CHANNEL}/operstate") as f:
            state = f.read().strip()
        with open(f"/sys/class/net/{CHANNEL}/flags") as f:
            flags = int(f.read().strip(), 16)
    except OSError as exc:  # pragma: no cover - depends on the kernel
        return f"cannot read state of {CHANNEL}: {exc}"
    if not flags & 0x1:  # IFF_UP
        return f"{CHANNEL} exists but is down (operstate={state}); 'ip link set up {CHANNEL}'"
    return None


@pytest.fixture
def vcan_channel() -> str:
    reason = _vcan_skip_reason()
    if reason:
        pytest.skip(reason)
    return CHANNEL


def _open(channel: str, **kwargs):
    return can.Bus(interface="socketcan", channel=channel, **kwargs)


def _recv_until(bus, deadline: float):
    """Return the next frame received before ``deadline`` (monotonic), or None."""
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        msg = bus.recv(timeout=remaining)
        if msg is not None:
            return msg


@pytest.fixture
def bus_pair(vcan_channel):
    tx = _open(vcan_channel)
    rx = _open(vcan_channel)
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def test_vcan_interface_is_socketcan(vcan_channel):
    with open(f"/sys/class/net/{vcan_channel}/type") as f:
        arphrd = int(f.read().strip())
    assert arphrd == 280, f"{vcan_channel} is not a CAN interface (ARPHRD={arphrd})"  # ARPHRD_CAN


def test_frame_roundtrip_between_two_buses(bus_pair):
    tx, rx = bus_pair
    sent = [
        can.Message(arbitration_id=0x123, data=bytes([1, 2, 3, 4, 5, 6, 7, 8]), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE0, data=b"\xde\xad", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    ]
    for msg in sent:
        tx.send(msg, timeout=RECV_TIMEOUT_S)

    deadline = time.monotonic() + RECV_TIMEOUT_S
    for want in sent:
        got = _recv_until(rx, deadline)
        assert got is not None, f"frame {want.arbitration_id:#x} not received within {RECV_TIMEOUT_S}s"
        assert got.arbitration_id == want.arbitration_id
        assert got.is_extended_id == want.is_extended_id
        assert got.dlc == len(want.data)
        assert bytes(got.data) == bytes(want.data)
        assert not got.is_error_frame

    # The sender does not receive its own frames (python-can's default).
    assert tx.recv(timeout=QUIET_S) is None


def test_receive_filter_drops_other_ids(vcan_channel):
    tx = _open(vcan_channel)
    rx = _open(
        vcan_channel,
        can_filters=[{"can_id": 0x120, "can_mask": 0x7F0, "extended": False}],
    )
    try:
        tx.send(can.Message(arbitration_id=0x200, data=b"\x00", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x125, data=b"\x11\x22", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x121, data=b"\x00", is_extended_id=True))
        tx.send(can.Message(arbitration_id=0x12F, data=b"\x33", is_extended_id=False))

        deadline = time.monotonic() + RECV_TIMEOUT_S
        got = [_recv_until(rx, deadline), _recv_until(rx, deadline)]
        assert [m and (m.arbitration_id, bytes(m.data)) for m in got] == [
            (0x125, b"\x11\x22"),
            (0x12F, b"\x33"),
        ]
        assert rx.recv(timeout=QUIET_S) is None, "a frame outside the filter was delivered"
    finally:
        tx.shutdown()
        rx.shutdown()


def test_fd_frames_with_bit_rate_switching_roundtrip(vcan_channel):
    """Protocol 2 (CAN FD) frames cross vcan0: a 64-byte SyncCommand and a 16-byte Feedback, BRS kept."""
    with open(f"/sys/class/net/{vcan_channel}/mtu") as f:
        mtu = int(f.read().strip())
    if mtu < 72:
        pytest.skip(f"{vcan_channel} has MTU {mtu}: CAN FD needs 72 (ip link set {vcan_channel} mtu 72)")
    import firmware_protocol as fp
    from firmware_protocol import codec_fd

    tx, rx = _open(vcan_channel, fd=True), _open(vcan_channel, fd=True)
    try:
        sent = [codec_fd.to_can_message(fp.SyncCommand(9, (fp.Setpoint(0.5, (1.0, -1.0), True, True),) * 8)),
                codec_fd.to_can_message(fp.FeedbackFD(16, 0.1, 0.2, fp.PitchState.LIFTED, fp.Fault.NONE, 9))]
        for msg in sent:
            tx.send(msg, timeout=RECV_TIMEOUT_S)
        deadline = time.monotonic() + RECV_TIMEOUT_S
        for want in sent:
            got = _recv_until(rx, deadline)
            assert got is not None, f"FD frame {want.arbitration_id:#x} not received within {RECV_TIMEOUT_S}s"
            assert got.is_fd and got.bitrate_switch and bytes(got.data) == bytes(want.data)
            assert codec_fd.from_can_message(got) == codec_fd.from_can_message(want)
    finally:
        tx.shutdown()
        rx.shutdown()


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_links_batched_send_and_receive_carry_what_python_can_carries(vcan_channel, fd):
    """On the real kernel: the tick's frames sent by one sendmmsg (amrd.io.can.fasttx.many_transmitter) and taken
    by the batched reader (amrd.io.can.fastrx.reader: recvmmsg) are the frames python-can's own recv sees on a
    third socket, in the same order, with kernel stamps in the send's time window; 40 frames (more than one
    receive batch) classic or FD."""
    if fd:
        with open(f"/sys/class/net/{vcan_channel}/mtu") as f:
            if int(f.read().strip()) < 72:
                pytest.skip(f"{vcan_channel} has no CAN FD MTU (72)")
    from amrd.io.can import heldio
    from amrd.io.can.fastrx import reader
    from amrd.io.can.fasttx import many_transmitter

    if not heldio.batch_available() or not heldio.sendmany_available():
        pytest.skip("this C library has no recvmmsg / sendmmsg")
    tx, rx, ref = (_open(vcan_channel, fd=fd) for _ in range(3))
    try:
        n = 40
        frames = [(0x100 + k, bytes((k + j) & 0xFF for j in range(16 if fd else 8))) for k in range(n)]
        send_many = many_transmitter(tx)
        assert send_many is not None
        t0 = time.time()
        for part in (frames[:17], frames[17:]):  # two ticks' worth, one call each
            send_many(part, fd, fd)
        t1 = time.time()
        take = reader(rx)
        deadline = time.monotonic() + RECV_TIMEOUT_S
        got = []
        while len(got) < n and time.monotonic() < deadline:
            m = take()
            if m is None:
                time.sleep(0.001)
                continue
            got.append(m)
        want = []
        while len(want) < n:
            m = _recv_until(ref, deadline)
            assert m is not None, f"python-can saw {len(want)} of {n} frames within {RECV_TIMEOUT_S}s"
            want.append(m)
        assert [(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch) for m in got] == \
            [(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch) for m in want] == \
            [(a, d, fd, fd) for a, d in frames]
        assert all(t0 - 1.0 <= m.timestamp <= t1 + 1.0 for m in got)
        assert [m.timestamp for m in got] == sorted(m.timestamp for m in got)
        assert take() is None
    finally:
        for b in (tx, rx, ref):
            b.shutdown()
