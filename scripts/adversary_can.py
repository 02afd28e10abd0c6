"""The CAN-side adversary, in-process on python-can's virtual bus: a second master, a flooded
bus, failing sends, a bad trace file and a kernel without SocketCAN, against the daemon with the stand-in
plant's reference nodes. Prints one markdown table row per probe (what was sent, how many, expected,
observed, time to fault) — the table of docs/reliability.md.

    PYTHONPATH=. python scripts/adversary_can.py [--build paper-n8] [--realtime-seconds 4] [--json FILE]

Lock-step probes run on a SteppedClock (one tick = one control period; the frames of a tick are sent
before it); the real-time probe runs the daemon's own loop on the monotonic clock with the plant and
the adversary in threads of this process. Every loop is bounded in ticks or seconds; nothing leaves
the process (virtual bus, no zenoh).
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import io
import itertools
import json
import os
import sys
import tempfile
import threading
import time

import can
import numpy as np

import firmware_protocol as fp
from amrd.cli import run as cli_run
from amrd.build.config import load_build
from amrd.runtime.clock import MonotonicClock
from amrd.runtime.daemon import Daemon
from amrd.io.links import make_daemon
from amrd.runtime.ports import NullNet
from amrd.testing.buses import FlakyBus, drain
from amrd.testing.lockstep import LockStep

_chan = itertools.count(1)
ROWS: list[dict] = []


def build_for(name: str, **sections):
    can_sec = {"interface": "virtual", "channel": f"adversary-can-{os.getpid()}-{next(_chan)}"}
    can_sec.update(sections.pop("can", {}))
    rt = {"selection_worker": "inline", "freeze_gc": False}
    rt.update(sections.pop("realtime", {}))
    return load_build(name).with_changes(can=can_sec, realtime=rt, **sections)


class Rig(LockStep):
    """The lock-step daemon + stand-in plant; `adv` is the adversary's bus, `sniff` a listener on the bus."""

    def __init__(self, build, dbus=None, clock=None):
        super().__init__(build, dbus=dbus, clock=clock)
        ch = build.can.channel
        self.adv = can.Bus(interface="virtual", channel=ch)
        self.sniff = can.Bus(interface="virtual", channel=ch)

    def pose(self):
        self.publish_pose()

    def step(self, n=1, before=None):
        for _ in range(n):
            if before is not None:
                before()
            super().step()

    def start(self):
        self.step(3)
        self.d.handle_command("trajectory", b'{"type": "line", "speed": 0.02}')
        self.d.handle_command("start", b"{}")
        self.step()
        assert self.d.state == "RUNNING", self.d.status()

    def until(self, pred, limit, before=None) -> int | None:
        """Ticks until pred() (bounded by `limit`), or None."""
        for i in range(1, limit + 1):
            self.step(before=before)
            if pred():
                return i
        return None

    def drain_sniff(self):
        return drain(self.sniff)

    def close(self):
        super().close()
        for b in (self.adv, self.sniff):
            b.shutdown()


def row(probe, sent, count, expected, observed, ttf, ok):
    ROWS.append({"probe": probe, "sent": sent, "count": count, "expected": expected, "observed": observed,
                 "time_to_fault": ttf, "ok": bool(ok)})


def ms(ticks, period):
    return f"{ticks * period * 1e3:.0f} ms ({ticks} ticks)" if ticks is not None else "never"


def frame(m: fp.Message) -> can.Message:
    return fp.to_can_message(m)


# ------------------------------------------------------------------ a second master

def probe_foreign(name, bname, frames, expect):
    r = Rig(build_for(bname))
    try:
        r.start()
        r.step(10)
        sent = [0]

        def before():
            for f in frames:
                r.adv.send(frame(f))
                sent[0] += 1

        n = r.until(lambda: r.d.state != "RUNNING", 50, before)
        r.drain_sniff()
        r.step(5, before)
        theirs = {fp.encode(f) for f in frames}
        cmds = [fp.from_can_message(m) for m in r.drain_sniff() if (fp.frame_kind(m.arbitration_id) or ("",))[0] == "Command"
                and (m.arbitration_id, bytes(m.data)) not in theirs]  # ours only
        off = not any(c.enable for c in cmds) and len(cmds) >= 5 * r.build.n
        ok = r.d.state == "FAULT" and expect in r.d.fault_reason and off
        row(name, ", ".join(type(f).__name__ + ("(active)" if isinstance(f, fp.EStop) and f.active else "")
                            for f in frames) + " from a third bus, every tick", sent[0],
            f"FAULT {expect}, our Commands Enable=0",
            f"{r.d.state}: {r.d.fault_reason}; {len(cmds)} Commands after, enabled: {sum(c.enable for c in cmds)}",
            ms(n, r.d.period), ok)
    finally:
        r.close()


def probe_two_daemons(bname):
    b = build_for(bname)
    r = Rig(b)
    ob = can.Bus(interface="virtual", channel=b.can.channel)
    onet = NullNet()
    other = make_daemon(b, clock=r.clock, can_bus=ob, net_port=onet)
    try:
        r.start()
        other.open()
        onet.put_pose({"seq": 1, "stamp": time.time(), "w": [float(x) for x in r.plant.w]})
        n = r.until(lambda: r.d.state == "FAULT", 20, before=other.tick)
        ok = "can_foreign_master" in r.d.fault_reason and "can_foreign_master" in other.faults
        row("two daemons, one bus", "a second Daemon (same build) ticking on the same channel", n or 0,
            "both see can_foreign_master; the RUNNING one FAULTs",
            f"first: {r.d.state} ({r.d.fault_reason}); second: faults {other.faults[:1]}", ms(n, r.d.period), ok)
    finally:
        other.close()
        r.close()
        ob.shutdown()


def probe_own_echo(bname, ticks=500):
    b = build_for(bname)
    ch = b.can.channel
    r = Rig(b, dbus=can.Bus(interface="virtual", channel=ch, receive_own_messages=True))
    try:
        r.start()
        r.step(ticks)
        c = r.d.reading.counters
        ok = r.d.state == "RUNNING" and not r.d.faults and c["own_echo_frames"] >= ticks * (b.n + 1)
        row("own echo", "the daemon's bus with receive_own_messages=True", ticks, "RUNNING, no fault",
            f"{r.d.state}, faults {r.d.faults}, {c['own_echo_frames']} echoes recognised", "-", ok)
    finally:
        r.close()


# ------------------------------------------------------------------ a flooded bus

FLOODS = {
    "unknown id 0x7F0": lambda: can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False),
    "Feedback of node 12 (not in the build)": lambda: frame(fp.Feedback(12, 0.1, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)),
    "short Feedback of node 1 (dlc 3)": lambda: can.Message(arbitration_id=fp.frame_id("Feedback", 1), data=b"\x00" * 3,
                                                           is_extended_id=False),
}


def probe_flood_spoof(bname, kind, per_tick=200, spoof_at=100, ticks=300):
    r = Rig(build_for(bname))
    try:
        r.start()
        mk = FLOODS[kind]
        spoof = frame(fp.Feedback(3, r.build.joint_angle_max + 0.3, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0))
        i = [0]

        def before():
            i[0] += 1
            for _ in range(per_tick):
                r.adv.send(mk())
            if i[0] == spoof_at:
                r.adv.send(spoof)

        r.step(spoof_at - 1, before)
        state_before = r.d.state
        n = r.until(lambda: r.d.state != "RUNNING", ticks - spoof_at, before)
        c = r.d.reading.counters
        ok = state_before == "RUNNING" and r.d.state == "STOPPED" and "joint angle" in r.d.stop_reason and n <= 2
        row(f"flood + spoofed Feedback ({kind})", f"{per_tick} frames/tick (= {per_tick * r.build.rate_hz:.0f}/s), one "
            f"Feedback node 3 yaw = limit + 0.3 rad at tick {spoof_at}", per_tick * (spoof_at + (n or 0)),
            "RUNNING under the flood; controlled stop (joint limit) within 2 ticks of the spoof",
            f"{state_before} until the spoof, then {r.d.state}: {r.d.stop_reason or r.d.fault_reason}; "
            f"ticks behind {c['rx_overflow']}",
            ms(n, r.d.period), ok)
    finally:
        r.close()


def probe_overload(bname, per_tick=5000, budget=0.01, need=5):
    r = Rig(build_for(bname, can={"rx_budget": budget, "rx_overload_ticks": need}))
    try:
        r.start()

        def before():
            for _ in range(per_tick):
                r.adv.send(FLOODS["unknown id 0x7F0"]())

        n = r.until(lambda: r.d.state == "FAULT", 40, before)
        ok = "can_rx_overload" in r.d.fault_reason and n is not None and n <= need + 1
        row("flood beyond the drain", f"{per_tick} frames/tick, can.rx_budget {budget} "
            f"({budget / r.build.rate_hz * 1e3:.2f} ms), rx_overload_ticks {need}", per_tick * (n or 40),
            "FAULT can_rx_overload after rx_overload_ticks ticks", f"{r.d.state}: {r.d.fault_reason}",
            ms(n, r.d.period), ok)
    finally:
        r.close()


def probe_silent_under_flood(bname, per_tick=200):
    r = Rig(build_for(bname))
    try:
        r.start()
        k = r.d.bus.fb_syncs

        def before():
            for _ in range(per_tick):
                r.adv.send(FLOODS["unknown id 0x7F0"]())

        r.step(20, before)
        r.plant.silent.add(3)
        n = r.until(lambda: r.d.state == "FAULT", 100, before)
        ok = r.d.fault_reason == "CAN fault: node4_feedback" and n == k + 2
        row("silent node under flood", f"node 4 stops answering, {per_tick} frames/tick of flood", per_tick * (20 + (n or 0)),
            f"FAULT node4_feedback at the first read with k + 1 = {k + 1} Syncs unanswered",
            f"{r.d.state}: {r.d.fault_reason}", ms(n, r.d.period), ok)
    finally:
        r.close()


def probe_host_stall(bname, stall=0.15):
    r = Rig(build_for(bname))
    try:
        r.start()
        r.step(10)
        r.pose()
        r.d.tick()  # a Sync sent; then the whole host stalls (the nodes do not run either)
        r.clock.advance(r.d.period + stall)
        r.pose()
        r.d.tick()
        nodes = [f for f in r.d.faults if f.startswith("node")]
        age = float(r.d.reading.feedback_age.min())
        r.plant.pump()
        r.clock.advance(r.d.period)
        r.step(20)
        ok = not nodes and r.d.state == "RUNNING"
        row("host stall", f"the clock jumps {stall * 1e3:.0f} ms, no frame in between", 1,
            "no nodeK_feedback (no Sync was sent, none is unanswered)",
            f"node faults {nodes or 'none'} (feedback wall age {age * 1e3:.0f} ms); {r.d.state} after", "-", ok)
    finally:
        r.close()


def probe_realtime_flood(bname, seconds=4.0, rate=20_000, spoof_at=2.0):
    """The daemon's own loop (monotonic clock), the plant in a thread, a flood thread at `rate`
    frames/s and, from `spoof_at`, a spoofer sending an out-of-limit Feedback of node 3 every 2 ms."""
    b = build_for(bname, realtime={"selection_worker": "thread"})
    r = Rig(b, clock=MonotonicClock())
    stop = threading.Event()
    sent = [0, 0]
    t_spoof = [None]
    stopped_at = [None]
    feedback_faults = []

    def flood():
        batch = max(1, rate // 500)
        t_next = time.monotonic()
        end = time.monotonic() + seconds
        while not stop.is_set() and time.monotonic() < end:
            for _ in range(batch):
                r.adv.send(FLOODS["unknown id 0x7F0"]())
            sent[0] += batch
            t_next += batch / rate
            dt = t_next - time.monotonic()
            if dt > 0:
                time.sleep(dt)

    def spoofer():
        m = frame(fp.Feedback(3, b.joint_angle_max + 0.3, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0))
        time.sleep(spoof_at)
        t_spoof[0] = time.monotonic()
        end = t_spoof[0] + seconds
        while not stop.is_set() and time.monotonic() < end:
            r.adv.send(m)
            sent[1] += 1
            time.sleep(0.002)

    def poses():
        while not stop.is_set():
            r.pose()
            st = r.d.state
            if st != "RUNNING" and stopped_at[0] is None and t_spoof[0] is not None:
                stopped_at[0] = time.monotonic()
            feedback_faults.extend(f for f in r.d.faults if f.endswith("_feedback"))
            time.sleep(0.005)

    try:
        r.plant.start_thread()
        r.pose()
        r.d.handle_command("trajectory", b'{"type": "line", "speed": 0.02}')
        th = [threading.Thread(target=f, daemon=True) for f in (poses,)]
        for t in th:
            t.start()
        runner = threading.Thread(target=lambda: r.d.run(until=r.clock.now() + seconds + 0.5), daemon=True)
        runner.start()
        time.sleep(0.3)
        r.d.handle_command("start", b"{}")
        time.sleep(0.1)
        running = r.d.state == "RUNNING"
        adv = [threading.Thread(target=f, daemon=True) for f in (flood, spoofer)]
        for t in adv:
            t.start()
        runner.join(timeout=seconds + 5)
        stop.set()
        for t in adv + th:
            t.join(timeout=2)
        react = (stopped_at[0] - t_spoof[0]) if (stopped_at[0] and t_spoof[0]) else None
        st = r.d.stats
        c = r.d.reading.counters
        ok = running and react is not None and react < 0.1 and "joint angle" in r.d.stop_reason and not feedback_faults
        row("real time: flood + spoof", f"{rate} frames/s for {seconds:g} s (thread), spoofed Feedback every 2 ms from "
            f"{spoof_at:g} s; daemon loop on the monotonic clock", sent[0] + sent[1],
            "RUNNING under the flood, no feedback timeout; controlled stop within a few ticks of the spoof",
            f"started {running}; {r.d.state}: {r.d.stop_reason}; feedback faults {sorted(set(feedback_faults)) or 'none'}; "
            f"ticks behind {c['rx_overflow']}; lateness p99 {st['lateness_us']['p99']:.0f} us; flood sent {sent[0]}",
            f"{react * 1e3:.0f} ms" if react is not None else "never", ok)
    finally:
        stop.set()
        r.plant.stop_thread()
        r.close()


# ------------------------------------------------------------------ send failures

def probe_send_failures(bname, every, expect, limit_s=3.0):
    b = build_for(bname)
    bus = FlakyBus(b.can.channel)
    r = Rig(b, dbus=bus)
    try:
        r.step(int(1.0 / r.d.period) + 1)
        r.start()
        bus.every = every
        c0 = r.d.reading.counters["tx_errors"]
        n = r.until(lambda: r.d.state != "RUNNING", int(limit_s / r.d.period))
        ev = sum(1 for e in r.d.events if e["kind"] == "can_tx_error")
        fails = r.d.reading.counters["tx_errors"] - c0
        if expect:
            ok = r.d.state == "FAULT" and expect in r.d.fault_reason and r.d.counters["write_errors"] == 0
            exp = f"FAULT {expect}, events at most 1/s"
        else:
            ok = n is None and r.d.state == "RUNNING"
            exp = "RUNNING (below the rate), counted"
        row(f"send fails 1 in {every}", f"RuntimeError from bus.send "
            f"({100 / every:.0f} % of sends)", fails, exp,
            f"{r.d.state}: {r.d.fault_reason or '-'}; {ev} can_tx_error events; {fails} failures",
            ms(n, r.d.period) if expect else "-", ok)
    finally:
        r.close()


# ------------------------------------------------------------------ start-up errors

def run_cli(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli_run.main(["run", "--config", "paper-n8", "--max-seconds", "0.05", *argv])
    return rc, err.getvalue().strip()


def probe_trace():
    with tempfile.TemporaryDirectory() as d:
        for what, path in (("unknown extension", os.path.join(d, "trace.xyz")),
                           ("no extension", os.path.join(d, "trace")),
                           ("unwritable path", os.path.join(d, "missing", "trace.blf"))):
            rc, err = run_cli(["--can-interface", "virtual", "--can-channel", f"adv-trace-{os.getpid()}", "--can-trace", path])
            ok = rc == 2 and len(err.splitlines()) == 1 and path in err and ".blf" in err and not os.path.exists(path)
            row(f"--can-trace {what}", path.replace(d, "$TMP"), 1, "exit 2, one line: the path and the formats",
                f"exit {rc}: {err.replace(d, '$TMP')}", "at start", ok)


def probe_socketcan():
    rc, err = run_cli([])  # the build's socketcan:can0
    real = "SocketCAN" in err and "modprobe" in err
    row("SocketCAN (this kernel)", "amrd run --config paper-n8 (socketcan:can0)", 1,
        "exit 2, one line naming SocketCAN, the interface and the fix (or a running daemon where SocketCAN exists)",
        f"exit {rc}: {err.splitlines()[0] if err else ''}", "at start", rc == 2 and len(err.splitlines()) == 1 and real)
    orig = can.Bus
    try:
        def nodev(**kw):
            raise OSError(errno.ENODEV, "No such device")

        can.Bus = nodev
        rc, err = run_cli(["--can-channel", "can7"])
    finally:
        can.Bus = orig
    row("SocketCAN interface missing (simulated ENODEV)", "amrd run --can-channel can7", 1,
        "exit 2, one line naming can7 and how to create it", f"exit {rc}: {err}", "at start",
        rc == 2 and len(err.splitlines()) == 1 and "can7" in err and "vcan" in err)


def hot_path_us(bname="paper-n8", ticks=2000, reps=5) -> float:
    """Median wall time of one CanLink read (the nodes' Feedback + WheelFeedback) + write (n Commands +
    Sync) on the virtual bus, best of `reps` runs of `ticks` ticks."""
    from amrd.io.can.link import CanLink
    from amrd.runtime.ports import ActuatorCommand

    b = build_for(bname)
    ch = b.can.channel
    mine, peer = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    link = CanLink(b, bus=mine)
    link.open(0.0)
    c = ActuatorCommand(np.full(b.n, 0.1), np.full(b.n_w, 1.0), np.zeros(b.n, dtype=bool), True)
    frames = []
    for nid in link.node_ids:
        frames.append(frame(fp.Feedback(nid, 0.1, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)))
        frames.append(frame(fp.WheelFeedback(nid, (0.1, 0.2), (0.0, 0.0))))
    best = []
    try:
        for _ in range(reps):
            dt = []
            for t in range(ticks):
                for m in frames:
                    peer.send(m)
                t0 = time.perf_counter()
                link.read(0.01 * t)
                link.write(c, t, 0.01 * t)
                dt.append(time.perf_counter() - t0)
                while peer.recv(timeout=0.0) is not None:
                    pass
            best.append(float(np.median(dt)) * 1e6)
    finally:
        link.close()
        mine.shutdown()
        peer.shutdown()
    return min(best)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default="paper-n8")
    ap.add_argument("--realtime-seconds", type=float, default=4.0, help="0 = skip the real-time probe")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--hot-path", action="store_true", help="only measure the link's read + write per tick")
    a = ap.parse_args(argv)
    b = a.build
    if a.hot_path:
        print(f"CanLink read + write per tick: {hot_path_us(b):.1f} us (median of 2000 ticks, best of 5)")
        return 0
    t0 = time.perf_counter()
    probe_foreign("foreign Sync", b, [fp.Sync(40000)], "can_foreign_master")
    probe_foreign("foreign Command", b, [fp.Command(3, 0.5, (1.0, 0.0), False, True, 7)], "can_foreign_master")
    probe_foreign("foreign EStop release", b, [fp.EStop(False)], "can_foreign_master")
    probe_foreign("foreign Reset", b, [fp.Reset(0)], "can_foreign_master")
    probe_foreign("foreign EStop", b, [fp.EStop(True)], "can_foreign_estop")
    probe_two_daemons(b)
    probe_own_echo(b)
    for kind in FLOODS:
        probe_flood_spoof(b, kind)
    probe_overload(b)
    probe_silent_under_flood(b)
    probe_host_stall(b)
    if a.realtime_seconds > 0:
        probe_realtime_flood(b, seconds=a.realtime_seconds)
    probe_send_failures(b, 2, "can_tx_rate")
    probe_send_failures(b, 1, "can_tx")
    probe_send_failures(b, 20, None)
    probe_trace()
    probe_socketcan()
    print("| probe | sent | how many | expected | observed | time to fault | pass |")
    print("|---|---|---|---|---|---|---|")
    for r in ROWS:
        print(f"| {r['probe']} | {r['sent']} | {r['count']} | {r['expected']} | {r['observed']} | {r['time_to_fault']} | "
              f"{'yes' if r['ok'] else '**NO**'} |")
    bad = [r["probe"] for r in ROWS if not r["ok"]]
    print(f"\n{len(ROWS)} probes, {len(ROWS) - len(bad)} as expected, {time.perf_counter() - t0:.1f} s"
          + (f"; unexpected: {', '.join(bad)}" if bad else ""))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(ROWS, f, indent=1)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
