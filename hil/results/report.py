"""`--report DIR`: the paper-style figures of a HIL run (amrd.sim.plots, Agg backend), a tick-lateness histogram
(real-time runs only), the metrics JSON and the MCAP recording (hil.results.mcap)."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from amrd.atomicfile import write_atomic
from amrd.jsonsafe import json_safe

from hil.results import mcap as foxglove_mcap
from hil.results.metrics import padded_obstacles, true_clearance
from amrd.sim.plots import pyplot


def plot_series(run) -> dict:
    """The daemon's view (telemetry) for amrd.sim.plots, with the plant's true pose and joints and the footprint
    clearance of the true state."""
    r = run.series
    T = len(r.get("t", ()))
    if not T:
        return {}
    ob = padded_obstacles(r["obstacles"])
    w_d = np.asarray(r["w_d"], dtype=float)
    return {
        "t": np.asarray(r["t"]), "w": np.asarray(r["w_true"]), "w_d": w_d, "phi": np.asarray(r["phi_true"]),
        "u": np.asarray(r["u"]), "lifted": np.asarray(r["lifted_true"]), "mode": np.asarray(r["mode"]),
        "s": np.asarray(r["s"]), "V": np.asarray(r["V"]), "d_min": np.asarray(r["d_min"]), "obstacles": ob,
        "clearance": true_clearance(run)[1],
    }


def lateness_histogram(run, path: Path) -> Path | None:
    """The daemon's wake-up lateness beside cyclictest's percentiles; None for a lock-step run (the
    simulator owns time there: there is no wall-clock lateness to show) or a run without ticks."""
    if run.o.clock == "lockstep":
        return None

    d = run.daemon
    lat = None
    try:
        lat = d.loop.lateness.values() * 1e6
    except Exception:
        return None
    if not lat.size:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    if lat.max() > 0:
        bins = np.logspace(0, math.log10(max(lat.max(), 10.0)) + 0.05, 60)
        ax.hist(np.maximum(lat, 1.0), bins=bins, color="tab:blue", alpha=0.8, label="daemon wake-up lateness")
        ax.set_xscale("log")
        ct = run.metrics.get("cyclictest_us")
        if ct:
            for q, ls in (("p50", ":"), ("p99", "--"), ("max", "-")):
                ax.axvline(max(ct[q], 1.0), color="tab:red", ls=ls, label=f"cyclictest {q} {ct[q]:.0f} µs")
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "every tick on time (lateness 0 µs)", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("lateness [µs]")
    ax.set_ylabel("ticks")
    ax.set_title(f"tick lateness — {run.sc.name}, {run.o.clock}, {run.build.rate_hz:g} Hz")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(run, outdir) -> dict:
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    s = plot_series(run)
    if s:
        from amrd.sim.plots import paper_figures

        title = f"HIL {run.sc.name} — {run.build.controller} — {run.o.clock}"
        files += [str(p) for p in paper_figures(run.build, s, out, prefix=f"{run.sc.name}_{run.build.controller}",
                                                title=title)]
    p = lateness_histogram(run, out / f"{run.sc.name}_{run.build.controller}_lateness.png")
    if p:
        files.append(str(p))
    mcap, why_not = foxglove_mcap.close(run)
    if mcap:
        files.append(str(mcap))
    if why_not:
        print(f"amr-hil: {'MCAP ' if mcap else 'no MCAP recording: '}{why_not}", file=sys.stderr)
        run.metrics.setdefault("events_report", []).append({"kind": "recording_ended" if mcap else "no_recording",
                                                             "detail": why_not})
    mpath = out / f"{run.sc.name}_{run.build.controller}_metrics.json"
    write_atomic(mpath, json.dumps(json_safe({k: v for k, v in run.metrics.items() if k != "report"}), indent=2))
    files.append(str(mpath))
    return {"dir": str(out), "files": [Path(f).name for f in files]}
