"""The CAN receive half of another checkout vs this one, in ONE process, alternated read by read (the host's
load drifts alike for both): the same tick of paper-n8's node frames (classic: Feedback + WheelFeedback per
node; FD: the one Feedback; the Heartbeats every HB_EVERY-th read), handed to `CanLink.read` by a bus whose
`recv_nowait` pops prebuilt RxFrames (no I/O: the drain, the decode and the read's own work). The other
checkout's amrd/io/can/rx.py, tables.py and rxcodec.py (its lean decoders) are loaded under other names into
this process and its CanReceiver replaces the link's; everything else is this tree's (the Sync ledger too: a
receive half that passes no counter has the ledger place its Feedback by the stamp, as before).

    python scripts/rx_drain_ab.py OTHER_CHECKOUT [--reps 3000]

Prints per configuration the drain alone and the whole read: CPU (thread time) p50 / p99 per read [us].
"""
from __future__ import annotations

import argparse
import collections
import importlib.util
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import rx_bench as rb  # noqa: E402
from amrd.io.can.fastrx import RxFrame  # noqa: E402
from amrd.io.can.link import CanLink  # noqa: E402

HB_EVERY = 10  # a Heartbeat per node every this many reads (100 Hz: every 100 ms)


def _load(name: str, path: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def other_receiver(tree: str):
    """(FastTables, CanReceiver) of another checkout (its rx.py importing its own tables.py, that its own
    rxcodec.py)."""
    base = os.path.join(os.path.abspath(tree), "amrd", "io", "can")
    names = ("amrd.io.can.rxcodec", "amrd.io.can.tables")
    saved = {k: sys.modules[k] for k in names}
    try:
        if os.path.isfile(os.path.join(base, "rxcodec.py")):
            sys.modules[names[0]] = _load("other_can_rxcodec", os.path.join(base, "rxcodec.py"))
        tables = _load("other_can_tables", os.path.join(base, "tables.py"))
        sys.modules[names[1]] = tables
        rx = _load("other_can_rx", os.path.join(base, "rx.py"))
    finally:
        sys.modules.update(saved)
    return tables.FastTables, rx.CanReceiver


class ListBus:
    """Frames handed in; `recv_nowait` (the link's fast reader) gives them in order."""

    state = None

    def __init__(self):
        self.q = collections.deque()

    def recv_nowait(self):
        return self.q.popleft() if self.q else None

    def recv(self, timeout=None):
        return self.recv_nowait()

    def send(self, m, timeout=None):
        pass


def _link(b, other):
    bus = ListBus()
    link = CanLink(b, bus=bus)
    if other is not None:
        tables_cls, rx_cls = other
        r = link.rx
        tables = tables_cls(link.proto, link.fd, link.node_ids, link.wheel_slots, link.n)
        link.rx = rx_cls(link.proto, link.node_ids, link.wheel_slots, tables, link.ledger, link.sink, link.foreign,
                         link._trace, r.rx_budget_s, r.fb_timeout, r.rx_overload_ticks)
        link.rx.by_channel = r.by_channel
    return link, bus


def run(fd: bool, reps: int, other, drain_only: bool) -> str:
    b = rb.load_build("paper-n8").with_changes(can={"fd": fd})
    frames = rb.tick_frames(b, fd)
    every = [RxFrame(0.0, m.arbitration_id, m.dlc, bytes(m.data), None, m.is_fd, m.bitrate_switch) for m in frames]
    hb = [m for m in every if (m.arbitration_id & 0x780) == 0x700]
    fb = [m for m in every if m not in hb]
    links = {"other": _link(b, other), "this": _link(b, None)}
    t = time.time()
    for link, _ in links.values():
        link.open(t)
    cpu = {k: [] for k in links}
    clock = time.thread_time_ns
    for r in range(reps):
        t += 0.0005
        for k in (("other", "this") if r % 2 else ("this", "other")):
            link, bus = links[k]
            now = time.time()
            tick = fb + hb if r % HB_EVERY == 0 else fb
            for m in tick:
                m.timestamp = now - 1e-4
            bus.q.extend(tick)
            link.ledger.sent(now - 2e-4, 256 * r + 3)  # the Commands in effect: counter 3, as the frames echo
            t0 = clock()
            if drain_only:
                link.rx.drain(bus, t, bus.recv_nowait)
            else:
                link.read(t)
            cpu[k].append(clock() - t0)
    want = reps * len(fb) + len(hb) * len(range(0, reps, HB_EVERY))
    for k, (link, _) in links.items():
        if link.counters["rx_frames"] != want or link.counters["decode_errors"]:
            raise SystemExit(f"{k}: not every frame decoded: {dict(link.counters)}")
    q = {k: (statistics.median(v) / 1e3, sorted(v)[int(0.99 * len(v))] / 1e3) for k, v in cpu.items()}
    return (f"{'FD     ' if fd else 'classic'} {len(fb):2d} frames (+{len(hb)} Heartbeats every {HB_EVERY}) "
            f"{'drain' if drain_only else 'read '}: other p50 {q['other'][0]:6.1f} p99 {q['other'][1]:6.1f} -> "
            f"this p50 {q['this'][0]:6.1f} p99 {q['this'][1]:6.1f} us (p50 {q['this'][0] / q['other'][0]:.2f}x)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", help="another checkout's directory (its amrd/io/can/rx.py and tables.py)")
    ap.add_argument("--reps", type=int, default=3000)
    a = ap.parse_args()
    if not os.path.isfile(os.path.join(a.other, "amrd", "io", "can", "rx.py")):
        print(f"rx_drain_ab: {a.other}: no amrd/io/can/rx.py there; give a checkout's directory", file=sys.stderr)
        return 2
    other = other_receiver(a.other)
    for fd in (False, True):
        print(run(fd, a.reps, other, drain_only=True))
        print(run(fd, a.reps, other, drain_only=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
