"""Where one robot row's ticks spend the loop thread's CPU, by function and by kind of tick: the probe behind
docs/performance.md §"The tick's tail".

    python scripts/tick_profile.py n8_500hz_fd 20                       # plain ticks against each kind
    python scripts/tick_profile.py n8_100hz_classic 20 --kind telemetry  # plain against one kind only

One row of `amrd.bench.robot.ROWS` runs in real time through the HIL (its nodes in their own process on the last
CPU), as `amrd bench` runs it, with a wrapper around each function of FUNCTIONS that adds the loop thread's CPU
time (`time.thread_time_ns`) it took to the current tick. At each tick's end the per-function times and the tick's
kinds (the daemon's tick tags) are kept. The table is the median per function over the plain ticks (no tag) and
over the ticks of each kind. What it covers: the loop thread's CPU in the wrapped calls (a call made by another
wrapped call is in both), each wrapper ~1-2 us dearer than the call alone; the phases' figures are the split's own.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import sys
import tempfile
import time

FUNCTIONS = (  # (module, class or None, function)
    ("amrd.io.can.rx", "CanReceiver", "drain"), ("amrd.io.can.link", "CanLink", "read"),
    ("amrd.runtime.intake", "Intake", "read"), ("amrd.runtime.daemon", "Daemon", "_update"),
    ("amrd.control.supervisor", None, "supervise"), ("amrd.control.supervisor", None, "_guarded_law"),
    ("amrd.control.supervisor", None, "_apply_selection"), ("amrd.control.supervisor", None, "_pitch_plan"),
    ("amrd.control.supervisor", None, "_pitch"), ("amrd.control.supervisor", None, "predict_state"),
    ("amrd.control.step", None, "control_step"), ("amrd.runtime.selector", "Selector", "submit"),
    ("amrd.runtime.selector", "Selector", "peek"), ("amrd.runtime.selector", "Selector", "take"),
    ("amrd.runtime.daemon", "Daemon", "_event"), ("amrd.runtime.journal", None, "log_event"),
    ("amrd.io.can.tx", "CanSender", "write"), ("amrd.runtime.daemon", "Daemon", "_publish_telemetry"),
)


def wrap_all(acc: dict) -> list[str]:
    """Wrap FUNCTIONS in place (the module's and the class's attribute, and any amrd module that imported the
    function by name); -> their labels in order."""
    clock, labels = time.thread_time_ns, []
    for mod, cls, fn in FUNCTIONS:
        owner = getattr(importlib.import_module(mod), cls) if cls else importlib.import_module(mod)
        f, label = getattr(owner, fn), f"{cls or mod.rsplit('.', 1)[-1]}.{fn}"
        acc[label] = 0
        labels.append(label)

        def w(*a, _f=f, _k=label, **k):
            t0 = clock()
            try:
                return _f(*a, **k)
            finally:
                acc[_k] += clock() - t0

        setattr(owner, fn, w)
        if cls is None:
            for m in list(sys.modules.values()):
                if getattr(m, "__name__", "").startswith("amrd") and getattr(m, fn, None) is f:
                    setattr(m, fn, w)
    return labels


def record(acc: dict, labels: list[str], rows: list, daemon: list) -> None:
    """Keep each committed tick's (phases' CPU [us], per-function CPU [us], tags) in `rows`."""
    from amrd.runtime import daemon as dm, ticksplit as ts

    commit, run = ts.TickSplit.commit, dm.Daemon.run

    def on_commit(self, tick_s, tags=()):
        last = self.last()  # the tick's phases {name: [wall, cpu]} [us], None for a tick that is not recorded
        if last is not None and daemon:
            rows.append(([cpu for _, cpu in last.values()], [acc[k] * 1e-3 for k in labels], tuple(tags)))
        for k in labels:
            acc[k] = 0
        return commit(self, tick_s, tags)

    def on_run(self, *a, **k):
        daemon.append(self)
        return run(self, *a, **k)

    ts.TickSplit.commit, dm.Daemon.run = on_commit, on_run


def table(rows: list, labels: list[str], kinds: list[str]) -> list[str]:
    import numpy as np

    rows = rows[len(rows) // 10:]  # the start-up's ticks left out
    ph = np.array([r[0] for r in rows], dtype=float)
    fn = np.array([r[1] for r in rows], dtype=float)
    groups = [("plain", np.array([not r[2] for r in rows]))] + [(k, np.array([k in r[2] for r in rows])) for k in kinds]
    groups = [(k, m) for k, m in groups if m.any()]
    out = [f"{'p50 of the loop thread CPU [us]':36s}" + "".join(f"{k[:14]:>15s}" for k, _ in groups),
           f"{'ticks':36s}" + "".join(f"{int(m.sum()):15d}" for _, m in groups)]
    for j, name in enumerate(("read", "supervise", "write", "publish")):
        out.append(f"{'phase ' + name:36s}" + "".join(f"{np.median(ph[m, j]):15.1f}" for _, m in groups))
    for i, label in enumerate(labels):
        vals = [np.median(fn[m, i]) for _, m in groups]
        if any(v > 0.05 for v in vals):
            out.append(f"{label:36s}" + "".join(f"{v:15.1f}" for v in vals))
    return out


def main(argv=None) -> int:
    from amrd.bench.robot import ROWS, row_build
    from amrd.runtime.ticksplit import KINDS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("row", choices=[r[0] for r in ROWS])
    ap.add_argument("seconds", type=float)
    ap.add_argument("--kind", action="append", choices=KINDS, help="the kinds to show (default: every kind seen)")
    args = ap.parse_args(argv)
    if not 1.0 <= args.seconds <= 600.0:
        ap.error("seconds: between 1 and 600")
    import yaml

    import hil.cli

    n, hz, fd, buses = next(r for r in ROWS if r[0] == args.row)[1:]
    acc, rows, daemon = {}, [], []
    labels = wrap_all(acc)
    record(acc, labels, rows, daemon)
    with tempfile.TemporaryDirectory(prefix="amr-tick-profile-") as tmp:
        path = os.path.join(tmp, "build.yaml")
        with open(path, "w") as f:
            yaml.safe_dump(row_build(n, hz, fd, buses), f)
        cpus = sorted(os.sched_getaffinity(0))
        with contextlib.redirect_stdout(io.StringIO()):  # the run's JSON: the table is this script's output
            hil.cli.main(["run", "--clock", "realtime", "--nodes", "process", "--build", path, "--duration",
                          f"{args.seconds:g}", "--json"] + (["--child-cpus", str(cpus[-1])] if len(cpus) > 1 else [])
                         + (["--can-fd"] if fd else []))
    if not rows:
        print("tick_profile: no tick recorded", file=sys.stderr)
        return 1
    print("\n".join(table(rows, labels, args.kind or list(KINDS))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
