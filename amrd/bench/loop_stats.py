"""The loop bench's statistics, pure functions of the recorded runs: the ticks around a selection against the
others of the same run (`in_selection`), loaded blocks against idle ones (`on_off`), and the per-rate
summary over the alternating runs (`summarize_loop`)."""
from __future__ import annotations

from amrd.bench.common import lat_stats, med, spread


def on_off(lat_us, t, blocks) -> dict:
    """Lateness of the wake-ups in the loaded blocks ("on") and in the idle ones ("off") of one run;
    p99_change = p99 on / p99 off - 1."""
    import numpy as np

    on = np.zeros(len(t), dtype=bool)
    off = np.zeros(len(t), dtype=bool)
    for a, e, busy in blocks:
        m = (t >= a) & (t < e)
        if busy:
            on |= m
        else:
            off |= m
    res = {"on": lat_stats(lat_us[on]), "off": lat_stats(lat_us[off])}
    p_on, p_off = res["on"]["p99"], res["off"]["p99"]
    res["p99_change"] = p_on / p_off - 1.0 if p_on is not None and p_off else None
    return res


SELECTION_MARGIN_S = 0.002  # the worker's decoding and encoding of its records around its elapsed_ms


def in_selection(lat_us, t, period: float, submitted: dict, took: dict, taken: dict) -> dict | None:
    """Within one active run, what the selection does to the loop: the ticks that woke while the worker
    computed (from the tick before the submission to submission + elapsed_ms + SELECTION_MARGIN_S) or
    around the hand-over at t_k (the tick that takes the result and the two after it) against the
    others, in the same run and so under the same machine state.
      change  p99 of all the run's ticks / p99 of the ticks outside those windows - 1: how much the
              selection moved the run's p99 (only these ticks carry its work: the worker's computation
              and the daemon's submit and take)
      exceed  ticks in the windows later than the other ticks' p99: about 1 % of them if the
              selection does not disturb the loop"""
    import numpy as np

    win = [(t0 - period, t0 + took[k] + SELECTION_MARGIN_S) for k, t0 in submitted.items() if k in took]
    win += [(t1 - period, t1 + 2.0 * period) for t1 in taken.values()]
    if not win or len(lat_us) == 0:
        return None
    inside = np.zeros(len(t), dtype=bool)
    for a, b in win:
        inside |= (t >= a) & (t <= b)
    li, lo = lat_us[inside], lat_us[~inside]
    if li.size == 0 or lo.size < 100:
        return None
    p99_out = float(np.percentile(lo, 99))
    p99_all = float(np.percentile(lat_us, 99))
    return {"n_in": int(li.size), "n_out": int(lo.size), "p50_in_us": float(np.median(li)),
            "p50_out_us": float(np.median(lo)), "max_in_us": float(li.max()), "p99_out_us": p99_out,
            "p99_all_us": p99_all, "change": p99_all / p99_out - 1.0 if p99_out > 0 else None,
            "exceed": int((li > p99_out).sum()), "selections": len(took),
            "worker_ms_median": float(np.median([took[k] for k in took])) * 1e3 if took else None}


def summarize_loop(runs: list[dict]) -> dict:
    """Per rate, from the alternating runs: per condition the per-run loop p99, cyclictest p99 and their
    ratio (median, min, max over runs); the judged figures:
      vs_cyclictest     median over the active runs of loop_p99 / cyclictest_p99 (same run, same window)
      selection_change  median active ratio / median inactive ratio - 1 (the OS's own wake-up latency,
                        measured at the same time, divided out)
    and, reported: raw_p99_change (median active loop p99 / median inactive loop p99 - 1), the paired
    changes (each inactive/active pair's ratio change) and how many pairs the active run was worse in."""
    out = {}
    for cond in ("inactive", "active"):
        rs = [r for r in runs if bool(r["active"]) == (cond == "active")]
        out[cond] = {"runs": len(rs),
                     "loop_p99_us": spread([r["lateness_us"]["p99"] for r in rs]),
                     "cyclictest_p99_us": spread([r["cyclictest_us"]["p99"] for r in rs]),
                     "ratio": spread([r["ratio_p99_vs_cyclictest"] for r in rs]),
                     "loop_max_us": spread([r["lateness_us"]["max"] for r in rs]),
                     "states": sorted({r["state"] for r in rs}),
                     "overruns": sum(r["overruns"] for r in rs), "ticks": sum(r["ticks"] for r in rs),
                     "selections": sum(r["selections"] for r in rs),
                     "selection_late": sum(r["selection_late"] for r in rs)}
    ra, ri = out["active"]["ratio"]["median"], out["inactive"]["ratio"]["median"]
    la, li = out["active"]["loop_p99_us"]["median"], out["inactive"]["loop_p99_us"]["median"]
    out["vs_cyclictest"] = ra
    out["selection_change"] = ra / ri - 1.0 if ra is not None and ri else None
    out["raw_p99_change"] = la / li - 1.0 if la is not None and li else None
    pairs = [(runs[i], runs[i + 1]) for i in range(0, len(runs) - 1, 2)]
    pc = []
    for p in pairs:
        a = next(r for r in p if r["active"])
        i = next(r for r in p if not r["active"])
        if a["ratio_p99_vs_cyclictest"] is not None and i["ratio_p99_vs_cyclictest"]:
            pc.append(a["ratio_p99_vs_cyclictest"] / i["ratio_p99_vs_cyclictest"] - 1.0)
    out["paired_change"] = spread(pc)
    out["pairs_active_worse"] = f"{sum(c > 0 for c in pc)}/{len(pc)}"
    out["placement_ok"] = all(r["placement"]["ok"] for r in runs)
    ins = [r["in_selection"] for r in runs if r["active"] and r.get("in_selection")]
    if ins:
        n_in = sum(x["n_in"] for x in ins)
        out["in_run"] = {"runs": len(ins), "ticks_in_selection": n_in, "exceed": sum(x["exceed"] for x in ins),
                         "change": spread([x["change"] for x in ins if x["change"] is not None]),
                         "exceed_fraction": sum(x["exceed"] for x in ins) / n_in if n_in else None,
                         "p50_in_over_out": spread([x["p50_in_us"] / x["p50_out_us"] for x in ins if x["p50_out_us"] > 0]),
                         "worker_ms_median": med([x["worker_ms_median"] for x in ins])}
    else:
        out["in_run"] = None
    return out

