"""The periods the loop misses, A against B in one run: one robot row (amrd.bench.robot) run `pairs` times with
one realtime knob at A and at B, alternately (A B A B ...: a host whose load changes during the run weighs on
both alike), each run's missed periods with their anatomy (amrd.runtime.tail). Per arm: the missed periods
and periods summed over its runs, the late wake-ups (cyclictest's verdict: the host's or the process's) and
the long ticks, the ticks' own wall and CPU p99, and every run's line.

    python -c "from amrd.bench.missed import bench_missed_ab, print_missed_ab; print_missed_ab(bench_missed_ab())"
"""
from __future__ import annotations

from amrd.bench.robot import ROWS, run_row
from amrd.runtime import tail

DEFAULT_KNOB = ("helper_fifo_priority", 0, 1)  # the helpers SCHED_OTHER (A, the default) / SCHED_FIFO 1 (B)


def bench_missed_ab(seconds: float = 20.0, pairs: int = 3, row: str = "n8_500hz_fd", knob=DEFAULT_KNOB) -> dict:
    spec = next((r for r in ROWS if r[0] == row), None)
    if spec is None:
        return {"error": f"row {row!r} unknown; expected one of {[r[0] for r in ROWS]}"}
    name, n, hz, fd, buses = spec
    key, a, b = knob
    arms = {"A": {"value": a, "runs": []}, "B": {"value": b, "runs": []}}
    for _ in range(int(pairs)):
        for arm in ("A", "B"):
            r = run_row(name, n, hz, fd, buses, seconds, realtime={key: arms[arm]["value"]})
            arms[arm]["runs"].append(r)
    for arm in arms.values():
        arm.update(_sum(arm["runs"]))
    return {"row": row, "seconds": seconds, "pairs": pairs, "knob": key, "arms": arms}


def _sum(runs: list[dict]) -> dict:
    ok = [r for r in runs if "error" not in r and r.get("missed")]
    missed = sum(r["missed"]["periods"] for r in ok)
    periods = sum(r["periods"] for r in ok)
    out = {"missed": missed, "periods": periods, "fraction": missed / periods if periods else 0.0,
           "runs_ok": len(ok), "errors": [r["error"] for r in runs if "error" in r]}
    for cause in tail.CAUSES:
        out[cause] = sum(r["missed"]["by_cause"][cause]["periods"] for r in ok)
    for v in (tail.HOST, tail.OWN):
        out[v] = sum((r["missed"].get("late_wake_up") or {}).get(v, 0) for r in ok)
    return out


def print_missed_ab(res: dict) -> None:
    if "error" in res:
        print(f"  missed A/B: {res['error']}")
        return
    print(f"  missed periods, {res['row']}, {res['knob']} A/B alternately, {res['pairs']} x {res['seconds']:g} s each")
    for arm, v in res["arms"].items():
        print(f"    {arm} ({res['knob']} = {v['value']}): missed {v['missed']} of {v['periods']} = "
              f"{100 * v['fraction']:.3f} %: {v[tail.WAKE]} in late wake-ups (of the wake-ups {v[tail.HOST]} seen late by "
              f"cyclictest too: host, {v[tail.OWN]} not), {v[tail.TICK]} in long ticks"
              + (f"; {len(v['errors'])} runs failed: {v['errors'][0]}" if v["errors"] else ""))
        for r in v["runs"]:
            if "error" in r:
                continue
            tk = r["tick_split_us"]["tick"]
            print(f"      {tail.summary(r['missed'], r['periods'])}; tick wall p99 {tk['wall']['p99']:.0f} "
                  f"cpu p99 {tk['cpu']['p99']:.0f} us; {r['final_state']}")
