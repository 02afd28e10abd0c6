"""Alternate `amrd bench`'s robot rows between two arms, pair by pair (A B, then B A, ...), on the same host in the
same minutes: the only comparison that survives this VM's load, which moves a row's tick by tens of per cent
between two runs of the same code (docs/performance.md §"The interpreter's build").

    python scripts/robot_ab.py --pairs 3 --seconds 20 --rows n8_100hz_classic,n8_500hz_fd --knob lock_memory_pages '"all"' '"touched"'
    python scripts/robot_ab.py --python /opt/py-shared/bin/python /usr/bin/python3 ...   # two interpreters' venvs
    python scripts/robot_ab.py --tree OTHER_CHECKOUT . ...                                # two checkouts (PYTHONPATH)

A knob is a `realtime` key of the row's build (values as JSON). Every run is one `amrd.bench.robot.run_row`
(the HIL in real time, its nodes in their own process) in a process of its own, started with the arm's
interpreter (`--python`) or with the arm's checkout first on PYTHONPATH (`--tree`). Each run prints one line;
the end prints, per row and arm, the median over pairs of the tick p50 / p99 [us], periods missed, the daemon's
CPU [% of a core] and the process's RSS. `--json FILE` keeps every run.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

ONE = """
import json, sys
from amrd.bench.robot import ROWS, run_row
name, seconds, knob, value = sys.argv[1], float(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
spec = next(r for r in ROWS if r[0] == name)
print("ROW " + json.dumps(run_row(*spec, seconds, realtime={knob: value} if knob else None), default=str))
"""


def arms(args) -> list[dict]:
    if args.knob:
        name, a, b = args.knob
        return [{"label": f"{name}={a}", "python": sys.executable, "env": {}, "knob": name, "value": a},
                {"label": f"{name}={b}", "python": sys.executable, "env": {}, "knob": name, "value": b}]
    if args.python:
        return [{"label": p, "python": p, "env": {}, "knob": "", "value": "null"} for p in args.python]
    return [{"label": t, "python": sys.executable, "env": {"PYTHONPATH": os.path.abspath(t)}, "knob": "", "value": "null"}
            for t in args.tree]


def run_one(arm: dict, row: str, seconds: float) -> dict:
    cwd = arm["env"].get("PYTHONPATH") or os.getcwd()
    try:
        p = subprocess.run([arm["python"], "-c", ONE, row, str(seconds), arm["knob"], arm["value"]], cwd=cwd,
                           env={**os.environ, **arm["env"]}, capture_output=True, text=True, timeout=seconds + 400)
    except subprocess.TimeoutExpired:
        return {"error": "no result in time"}
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("ROW ")), None)
    return json.loads(line[4:]) if line else {"error": (p.stderr.strip().splitlines() or ["no output"])[-1]}


def figures(r: dict) -> dict | None:
    if "error" in r:
        return None
    c = r.get("cpu") or {}
    return {"p50": r["tick_us"]["p50"], "p99": r["tick_us"]["p99"], "missed_pct": 100 * r["missed_fraction"],
            "cpu_pct": c.get("daemon_pct", float("nan")), "rss_mb": c.get("rss_kb", 0) / 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rows", default="n8_100hz_classic,n8_500hz_fd")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--knob", nargs=3, metavar=("NAME", "A", "B"))
    g.add_argument("--python", nargs=2, metavar=("PY_A", "PY_B"))
    g.add_argument("--tree", nargs=2, metavar=("DIR_A", "DIR_B"))
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    two, rows, runs = arms(args), args.rows.split(","), []
    for p in range(max(1, args.pairs)):
        for arm in (two if p % 2 == 0 else two[::-1]):
            for row in rows:
                r = run_one(arm, row, args.seconds)
                runs.append({"pair": p, "arm": arm["label"], "row": row, "r": r})
                f = figures(r)
                print(f"pair {p} {arm['label']:28.28s} {row:18s} " + (
                    f"tick {f['p50']:.0f} / {f['p99']:.0f} us, missed {f['missed_pct']:.2f} %, daemon {f['cpu_pct']:.1f} %, "
                    f"RSS {f['rss_mb']:.0f} MB, cyclictest p99 {r['cyclictest_us'].get('p99', float('nan')):.0f} us"
                    if f else f"error: {r['error']}"), flush=True)
                if args.json:
                    with open(args.json, "w") as fh:
                        json.dump(runs, fh, default=str)
    print("medians over pairs: tick p50 / p99 [us], missed [%], daemon CPU [%], RSS [MB]")
    for row in rows:
        for arm in two:
            fs = [f for x in runs if x["row"] == row and x["arm"] == arm["label"] for f in [figures(x["r"])] if f]
            if fs:
                m = {k: statistics.median(f[k] for f in fs) for k in fs[0]}
                print(f"  {row:18s} {arm['label']:28.28s} {m['p50']:.0f} / {m['p99']:.0f}, {m['missed_pct']:.2f}, "
                      f"{m['cpu_pct']:.1f}, {m['rss_mb']:.0f} ({len(fs)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
