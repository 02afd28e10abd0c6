"""The performance matrix of docs/performance.md: classic vs CAN FD, in-process vs cross-process nodes.

    python -m hil.studies.perf_matrix [--duration 20] [--build FILE] [--child-priority N] [--loop-pairs N]
                              [--skip-bench] [--save FILE] [--from FILE]

Runs, one after another (each bounded by a timeout):
  `amr-hil run --scenario paper --clock realtime --duration D --json` for {classic, --can-fd} x
  {--nodes thread, --nodes process [--child-priority N]}, with --build FILE in all four when given;
  `amrd bench --only-loop --json` classic and `--can-fd` (`--loop-pairs N` bounds each rate's pairs).
Prints two markdown tables (the HIL runs; the bench's loop part) with the load average before and after;
`--save` keeps the raw JSON documents, `--from` prints the tables from such a file without running.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from amrd.atomicfile import write_atomic

PROTOCOLS = (("classic", ["--can-classic"]), ("FD", ["--can-fd"]))
NODES = (("in-process", ["--nodes", "thread"]), ("cross-process", ["--nodes", "process"]))
HIL_SLACK_S = 240.0  # start-up, the preroll and the report on top of the run's duration
BENCH_TIMEOUT_S = 3600.0


def hil_argv(proto: list[str], nodes: list[str], duration: float, build: str | None, child_priority: int) -> list[str]:
    argv = [sys.executable, "-m", "hil.cli", "run", "--scenario", "paper", "--clock", "realtime", "--duration",
            f"{duration:g}", "--json", *proto, *nodes]
    if build:
        argv += ["--build", build]
    if child_priority and "process" in nodes:
        argv += ["--child-priority", str(child_priority)]
    return argv


def bench_argv(proto: list[str], loop_pairs: int | None) -> list[str]:
    argv = [sys.executable, "-m", "amrd.cli.main", "bench", "--only-loop", "--json", *proto]
    if loop_pairs:
        argv += ["--loop-pairs", str(loop_pairs)]
    return argv


def run_json(argv: list[str], timeout: float) -> dict:
    """One run's JSON document on stdout, or {"error": one line} (a failed or timed-out run is reported)."""
    t0 = time.monotonic()
    try:
        p = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"no result within {timeout:g} s"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"error": f"exit {p.returncode}: {tail}"}
    doc = json.loads(lines[-1])
    doc["_wall_s"] = time.monotonic() - t0
    return doc


def _f(v, nd: int = 0) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _pq(d: dict | None, *qs: str) -> str:
    d = d or {}
    return " / ".join(_f(d.get(q)) for q in qs)


def _trips(doc: dict) -> str:
    by = doc.get("trips_by_cause") or {}
    return ", ".join(f"{n} {c}" for c, n in sorted(by.items())) or "0"


def hil_rows(doc: dict) -> dict:
    """The table's figures of one `amr-hil run --json` document (or its error)."""
    if "error" in doc:
        return {"error": doc["error"]}
    fr = doc.get("frames") or {}
    syncs = fr.get("syncs") or doc.get("ticks") or 0
    per = (lambda k: f"{fr[k] / syncs:.1f}" if syncs and k in fr else "-")
    return {
        "lateness p50 / p99 / max [µs]": _pq(doc.get("lateness_us"), "p50", "p99", "max"),
        "cyclictest p50 / p99 / max, same run [µs]": _pq(doc.get("cyclictest_us"), "p50", "p99", "max"),
        "pose→CAN p50 / p99 [µs]": _pq(doc.get("pose_to_can_us"), "p50", "p99"),
        "sync_interval p50 / p99 [µs]": _pq(doc.get("sync_interval_us"), "p50", "p99"),
        "command_age p99 [µs]": _pq(doc.get("command_age_us"), "p99"),
        "feedback_age p99 [µs]": _pq(doc.get("feedback_age_us"), "p99"),
        "frames per tick, daemon sends / receives": f"{per('nodes_rx')} / {per('nodes_tx')}",
        "ticks / overruns / skipped": f"{doc.get('ticks', '-')} / {doc.get('overruns', '-')} / {doc.get('skipped', '-')}",
        "node timeouts": str(fr.get("node_timeouts", "-")),
        "final state": str(doc.get("final_state", "-")),
        "trips by cause": _trips(doc),
    }


def hil_table(cells: dict) -> str:
    """cells: {(protocol, nodes): document} -> a markdown table, one column per cell."""
    keys = list(cells)
    rows = {k: hil_rows(cells[k]) for k in keys}
    names = next((list(r) for r in rows.values() if "error" not in r), list(hil_rows({"frames": {}})))
    out = ["| | " + " | ".join(f"{p}, {n}" for p, n in keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for name in names:
        out.append(f"| {name} | " + " | ".join(rows[k].get(name, rows[k].get("error", "-")) for k in keys) + " |")
    return "\n".join(out)


def bench_rows(doc: dict) -> dict:
    """The loop part's figures per rate of one `amrd bench --only-loop --json` document."""
    if "error" in doc:
        return {"error": doc["error"]}
    lp = doc.get("loop") or {}
    if "skipped" in lp:
        return {"error": f"loop skipped: {lp['skipped']}"}
    out = {}
    for hz in (100, 500):
        s = lp.get(f"{hz}hz") or {}
        a, i = s.get("active") or {}, s.get("inactive") or {}
        sq = (s.get("sequential") or {}).get("checks") or {}
        vc, sc = sq.get("vs_cyclictest") or {}, sq.get("selection_in_run") or {}
        pc = (doc.get("pose_to_can_us") or {}).get(f"{hz}hz_active") or {}
        med = (lambda c, k: (c.get(k) or {}).get("median"))
        out[f"{hz} Hz loop p99, active / inactive (median of runs) [µs]"] = (
            f"{_f(med(a, 'loop_p99_us'))} / {_f(med(i, 'loop_p99_us'))}")
        out[f"{hz} Hz cyclictest p99, active runs [µs]"] = _f(med(a, "cyclictest_p99_us"))
        out[f"{hz} Hz active p99 / cyclictest: estimate [90 % CI], verdict"] = (
            f"{_f(vc.get('estimate'), 2)} [{_f(vc.get('lo'), 2)}, {_f(vc.get('hi'), 2)}] {vc.get('verdict', '-')}")
        out[f"{hz} Hz selection effect (in-run): estimate [90 % CI], verdict"] = (
            f"{_pct(sc.get('estimate'))} [{_pct(sc.get('lo'))}, {_pct(sc.get('hi'))}] {sc.get('verdict', '-')}")
        out[f"{hz} Hz pairs run"] = str(s.get("pairs_run", "-"))
        out[f"{hz} Hz pose→CAN p50 / p99, first active run [µs]"] = _pq(pc, "p50", "p99")
        out[f"{hz} Hz states"] = "/".join(sorted(set(a.get("states", [])) | set(i.get("states", [])))) or "-"
    return out


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:+.0f} %"


def bench_table(cells: dict) -> str:
    keys = list(cells)
    rows = {k: bench_rows(cells[k]) for k in keys}
    names = next((list(r) for r in rows.values() if "error" not in r), [])
    out = ["| `amrd bench --only-loop` | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    if not names:
        out.append("| | " + " | ".join(rows[k].get("error", "-") for k in keys) + " |")
    for name in names:
        out.append(f"| {name} | " + " | ".join(rows[k].get(name, rows[k].get("error", "-")) for k in keys) + " |")
    return "\n".join(out)


def report(saved: dict) -> str:
    hil = {tuple(k.split(" | ")): v for k, v in saved.get("hil", {}).items()}
    parts = [f"load average before: {saved.get('load_before', '-')}, after: {saved.get('load_after', '-')}",
             f"HIL: {saved.get('hil_command', '')}", "", hil_table(hil)]
    if saved.get("bench"):
        parts += ["", f"bench: {saved.get('bench_command', '')}", "", bench_table(saved["bench"])]
    return "\n".join(parts)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.studies.perf_matrix", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of each HIL run (default 20)")
    ap.add_argument("--build", default=None, help="the robot build of the HIL runs (name or file)")
    ap.add_argument("--child-priority", type=int, default=0, metavar="N",
                    help="--nodes process: SCHED_FIFO priority of the nodes' and mocap's processes (0: default)")
    ap.add_argument("--loop-pairs", type=int, default=None, metavar="N", help="amrd bench --loop-pairs N")
    ap.add_argument("--skip-bench", action="store_true", help="only the four HIL runs")
    ap.add_argument("--save", default=None, metavar="FILE", help="write the raw JSON documents here")
    ap.add_argument("--from", dest="from_file", default=None, metavar="FILE",
                    help="print the tables of a --save file, run nothing")
    a = ap.parse_args(argv)
    if a.from_file:
        try:
            with open(a.from_file) as f:
                saved = json.load(f)
        except (OSError, ValueError) as e:
            print(f"perf_matrix: --from {a.from_file}: cannot read it ({e})", file=sys.stderr)
            return 2
        print(report(saved))
        return 0
    if not a.duration > 0:
        print(f"perf_matrix: --duration: got {a.duration:g}, expected > 0 s", file=sys.stderr)
        return 2
    if not 0 <= a.child_priority <= 99:
        print(f"perf_matrix: --child-priority: got {a.child_priority}, expected 0..99", file=sys.stderr)
        return 2
    saved = {"load_before": _load(), "hil": {}, "bench": {},
             "hil_command": " ".join(hil_argv(["[--can-fd]"], ["--nodes", "thread|process"], a.duration, a.build,
                                              a.child_priority)[1:]),
             "bench_command": " ".join(bench_argv(["[--can-fd]"], a.loop_pairs)[1:])}
    for pname, proto in PROTOCOLS:
        for nname, nodes in NODES:
            print(f"perf_matrix: HIL {pname}, {nname} ...", file=sys.stderr, flush=True)
            saved["hil"][f"{pname} | {nname}"] = run_json(hil_argv(proto, nodes, a.duration, a.build, a.child_priority),
                                                         a.duration + HIL_SLACK_S)
    if not a.skip_bench:
        for pname, proto in PROTOCOLS:
            print(f"perf_matrix: amrd bench --only-loop, {pname} ...", file=sys.stderr, flush=True)
            saved["bench"][pname] = run_json(bench_argv(proto, a.loop_pairs), BENCH_TIMEOUT_S)
    saved["load_after"] = _load()
    if a.save:
        write_atomic(a.save, json.dumps(saved))
    print(report(saved))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
