"""Where a tick's time goes: read / supervise / write / publish, each as wall time and as the loop thread's
CPU time (the difference is time the thread waited: for the interpreter lock, a page fault, the host).

Recorded on the loop thread at the price of two clock reads per phase boundary: `begin()` at the start of
the tick, `mark()` after each phase (PHASES, in order), `commit()` at its end, which copies the marks into
one row of a preallocated ring (array('q'), no allocation, no numpy). The whole tick is bracketed by the
first and last marks, so the phases add up to it exactly; the tick's own duration as the daemon measures
it (`tick_us`) is stored beside them and must agree.

Each row also keeps what the tick did beyond the plain read -> update -> write: the daemon's tick tags
(`Daemon.tick_tags`: a selection submitted, peeked or taken, telemetry built, an event published, ...) as a bit
mask of KINDS, so that `kinds()` can say what the tick's tail is made of: per kind, how many ticks and their
p50 / p99, and of the ticks above the whole tick's p99, how many carried each kind (ros2_control's overrun
reports name the controller that overran; a tick's p99 is often made by the few ticks that do more).

`stats()` reads the ring (a copy, from any thread: a row written meanwhile is at worst one tick mixed) and
computes p50 / p99 / max / mean per phase and for the whole tick, in microseconds, with numpy: it is meant
for the telemetry thread, the status reply and the benchmarks, never for the tick. `stats(kinds=True)` adds
`kinds()` (the daemon's stats: the real-time HIL JSON and the bench; not the telemetry's once-a-second split).
"""
from __future__ import annotations

import time
from array import array

import numpy as np

PHASES = ("read", "supervise", "write", "publish")
_NP = len(PHASES) + 1  # marks per tick: begin + one after each phase
_STRIDE = 2 * _NP + 2  # wall marks, cpu marks, the tick's own duration [ns], its kinds (bit mask)
# What a tick did beyond the plain tick, from the daemon's tick tags; "event": any other event it published
# (state, guard, rate_limit, a node's state, ...). "plain" in kinds(): a tick with none of them.
KINDS = ("telemetry", "plan", "command", "selection_submitted", "selection_peeked", "selection_taken",
         "switch_due", "mode_switch", "lift_sequence", "event")
_BIT = {k: 1 << i for i, k in enumerate(KINDS)}
_EVENT = _BIT["event"]


class TickSplit:
    def __init__(self, size: int = 4096):
        self.size = int(size)
        self._ring = array("q", bytes(8 * _STRIDE * self.size))
        self._row = array("q", bytes(8 * _STRIDE))
        self._k = 0  # marks taken this tick
        self._i = 0  # next row
        self.n = 0  # rows filled (<= size)
        self.ticks = 0  # rows committed since clear()

    # ---------------------------------------------------------------- the loop thread
    def begin(self) -> None:
        r = self._row
        r[0] = time.perf_counter_ns()
        r[_NP] = time.thread_time_ns()
        self._k = 1

    def mark(self) -> None:
        """The end of the next phase (PHASES order)."""
        k = self._k
        if k < _NP:
            r = self._row
            r[k] = time.perf_counter_ns()
            r[_NP + k] = time.thread_time_ns()
            self._k = k + 1

    def abandon(self) -> None:
        """This tick is not recorded (it raised between two marks)."""
        self._k = _NP + 1

    def commit(self, tick_s: float, tags=()) -> None:
        """The tick ended; `tick_s` its duration as the daemon measured it, `tags` what it did (the daemon's
        tick tags; usually none). A tick without every mark, or abandoned, is not recorded."""
        if self._k != _NP:
            return
        r = self._row
        r[2 * _NP] = int(tick_s * 1e9)
        m = 0
        for t in tags:
            m |= _BIT.get(t, _EVENT)
        r[2 * _NP + 1] = m
        o = self._i * _STRIDE
        self._ring[o:o + _STRIDE] = r
        self._i = (self._i + 1) % self.size
        if self.n < self.size:
            self.n += 1
        self.ticks += 1

    def clear(self) -> None:
        self.n = self._i = self.ticks = 0

    def last(self) -> dict | None:
        """The tick just committed: {phase: [wall, cpu]} [us]; None if it was abandoned or not ended. For the
        loop's thread at a tick's end (amrd.runtime.tail: a missed period or a worst tick), never per tick."""
        if self._k != _NP:
            return None
        r = self._row
        return {name: [round((r[j + 1] - r[j]) * 1e-3, 1), round((r[_NP + j + 1] - r[_NP + j]) * 1e-3, 1)]
                for j, name in enumerate(PHASES)}

    # ---------------------------------------------------------------- any other thread
    def rows(self) -> np.ndarray:
        """(n, _STRIDE) int64 copy of the filled rows."""
        n = self.n
        a = np.frombuffer(self._ring, dtype=np.int64).reshape(self.size, _STRIDE)
        return a[:n].copy()

    def durations(self) -> dict:
        """{'wall': (n, P), 'cpu': (n, P), 'tick_wall', 'tick_cpu', 'tick_us_own'} in microseconds, 'kinds' (n,)
        int64 bit masks of KINDS."""
        rows = self.rows()
        a = rows.astype(float)
        wall = np.diff(a[:, :_NP], axis=1) * 1e-3
        cpu = np.diff(a[:, _NP:2 * _NP], axis=1) * 1e-3
        return {"wall": wall, "cpu": cpu, "tick_wall": wall.sum(axis=1), "tick_cpu": cpu.sum(axis=1),
                "tick_us_own": a[:, 2 * _NP] * 1e-3, "kinds": rows[:, 2 * _NP + 1]}

    def kinds(self, d: dict | None = None) -> dict:
        """What the tick's tail is made of, from the whole tick's wall time [us]:
        {'plain' and each kind seen: {n, p50, p99}, 'tail': {'over_us' (the p99 of all ticks), 'n' (ticks above it),
        'plain' and each kind: how many of those ticks carried it}}. A tick may carry several kinds."""
        d = self.durations() if d is None else d
        t, masks = d["tick_wall"], d["kinds"]
        if len(t) == 0:
            return {"tail": {"over_us": 0.0, "n": 0}}
        over = float(np.percentile(t, 99))
        tail = t > over
        groups = [("plain", masks == 0)] + [(k, (masks & b) != 0) for k, b in _BIT.items()]
        out: dict = {}
        counts = {"over_us": over, "n": int(tail.sum())}
        for name, sel in groups:
            n = int(sel.sum())
            if n == 0:
                continue
            p50, p99 = np.percentile(t[sel], (50, 99)).tolist()
            out[name] = {"n": n, "p50": p50, "p99": p99}
            counts[name] = int((sel & tail).sum())
        out["tail"] = counts
        return out

    def stats(self, kinds: bool = False) -> dict:
        """{phase: {'wall': {p50, p99, max, mean}, 'cpu': {...}}, ..., 'tick': {...}, 'n': ticks} [us]. Every
        series at once (one percentile call over the series as rows: a few hundred us for a full ring, where
        one call per series took milliseconds, holding the interpreter lock the loop wants meanwhile); each
        row's figures are those of the series alone (the same interpolation, the same pairwise sums).
        kinds=True adds 'kinds' (`kinds()`)."""
        d = self.durations()
        n = int(d["wall"].shape[0])
        out: dict = {"n": n}
        names = [(name, kind) for kind in ("wall", "cpu") for name in PHASES] + [
            ("tick", "wall"), ("tick", "cpu"), ("tick", "own")]
        if n == 0:
            q = [{"p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}] * len(names)
        else:
            rows = np.ascontiguousarray(np.vstack([d["wall"].T, d["cpu"].T, d["tick_wall"], d["tick_cpu"],
                                                   d["tick_us_own"]]))
            p50, p99 = np.percentile(rows, (50, 99), axis=1)
            mx, mean = rows.max(axis=1), rows.mean(axis=1)
            q = [{"p50": float(a), "p99": float(b), "max": float(c), "mean": float(e)}
                 for a, b, c, e in zip(p50.tolist(), p99.tolist(), mx.tolist(), mean.tolist())]
        for (name, kind), v in zip(names, q):
            out.setdefault(name, {})[kind] = dict(v)
        if kinds:
            out["kinds"] = self.kinds(d)
        return out


def compact(st: dict) -> dict:
    """The telemetry's `tick_split`: per phase and the whole tick, wall and cpu p50/p99/max [us], 1 decimal."""
    out = {"n": st["n"]}
    for name in (*PHASES, "tick"):
        out[name] = {kind: {k: round(st[name][kind][k], 1) for k in ("p50", "p99", "max")} for kind in ("wall", "cpu")}
    return out


def kinds_text(kd: dict) -> str:
    """`kinds()` as two clauses: each kind's tick p50 / p99 and count, most frequent first, then what the ticks
    above the p99 carried."""
    tail = kd.get("tail", {})
    rows = sorted(((k, v) for k, v in kd.items() if k != "tail"), key=lambda kv: -kv[1]["n"])
    by = ", ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f} ({v['n']})" for k, v in rows)
    carried = sorted(((k, c) for k, c in tail.items() if k not in ("over_us", "n") and c), key=lambda kc: -kc[1])
    over = ", ".join(f"{k} {c}" for k, c in carried) or "none"
    return (f"tick by kind, wall p50/p99 us (ticks): {by}; the {tail.get('n', 0)} ticks over p99 "
            f"{tail.get('over_us', 0.0):.0f} us carried: {over}")
