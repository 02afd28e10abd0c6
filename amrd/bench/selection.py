"""Mode selection: `select_ms` (reduced and full tables on the recorded states), `select_agreement` (the
fast prediction against a fine-step reference) and the beam search against the exhaustive one (`beam`)."""
from __future__ import annotations

from amrd.bench.common import med, pct, recorded_states, scaled_build
from amrd.build.config import load_build
from amrd.control.selection import select_mode
from amrd.model.modes import mode_table


def bench_select(quick: bool) -> dict:
    """Median and p90 selection time on the reduced and the full table, and the agreement."""

    b = load_build("paper-n8")
    states = recorded_states(b, duration=8.0 if quick else 25.0)
    reps = 1 if quick else 3
    out = {}
    for kind in ("reduced", "full"):
        t = mode_table(b, kind)
        ms = []
        for _ in range(reps):
            for c, p, cur in states:
                ms.append(select_mode(b, t, p, current=cur, controller=c, strategy="exhaustive").elapsed_ms)
        out[kind] = {"median": med(ms), "p90": pct(ms, 90), "n_modes": len(t)}
    out["ratio_full_reduced"] = out["full"]["median"] / out["reduced"]["median"]
    out["prediction_dt_s"] = b.selection.prediction_dt
    out["integrator"] = b.selection.integrator
    # the agreement set: >= 50 smooth states (the paper scenario run with the full and with the reduced
    # table: 25 switching times each), and the previous controller's 25 (full table), reported apart
    ag = states + recorded_states(b, controllers=("smooth",), duration=8.0 if quick else 25.0, modes="reduced")
    out["agreement"] = agreement(b, ag if not quick else ag[:: max(1, len(ag) // 12)])
    return out


REFERENCE = {"dt": 0.01, "integrator": "heun", "exact_w": False}  # the fine-step reference prediction


NEAR_TIE = 1e-3  # documented near-tie: the fast choice within 0.1 % of the reference optimum (J judged by the reference)


def agreement(b, states) -> dict:
    """select_agreement: on each recorded state, the fast selection (the build's defaults) vs a fine-step
    reference: dt = 10 ms, Heun, w integrated from the constraints' w_dot (not the closed form), the same
    constraints — stability checked at the same instants (the fast path's check instants, selection.check_dt
    or every fast step). Strict (same mode) is the judged figure; also reported: near-ties, the agreement
    against a reference that checks stability at every 10 ms step, and the regret (the fast choice's J
    on the reference prediction). Per controller; 'smooth' (the shipped default) is judged."""
    import numpy as np


    t = mode_table(b, "full")
    sel = b.selection
    steps = max(1, int(round(b.dT / sel.prediction_dt)))
    check = sel.check_dt or b.dT / steps
    per = {}
    ref_ms = []
    for c, p, cur in states:
        fast = select_mode(b, t, p, current=cur, controller=c)
        ref = select_mode(b, t, p, current=cur, controller=c, check_dt=check, **REFERENCE)
        dense = (select_mode(b, t, p, current=cur, controller=c, check_dt=REFERENCE["dt"], **REFERENCE)
                 if c == "smooth" else None)
        ref_ms.append(ref.elapsed_ms)
        Jr = ref.J[ref.index]
        rg = (ref.J[fast.index] - Jr) / abs(Jr) if np.isfinite(Jr) and Jr else 0.0
        per.setdefault(c, []).append((fast.index == ref.index, rg, dense is None or fast.index == dense.index))
    out = {"reference": dict(REFERENCE, check_dt=check), "reference_ms_median": med(ref_ms)}
    for c, v in per.items():
        same = np.array([x[0] for x in v])
        rg = np.array([x[1] for x in v], dtype=float)
        out[c] = {"fraction": float(same.mean()), "states": len(v),
                  "near_tie_fraction": float(np.mean(same | (rg <= NEAR_TIE))),
                  "dense_check_fraction": float(np.mean([x[2] for x in v])) if c == "smooth" else None,
                  "regret_max": float(rg.max()), "regret_median": med(rg)}
    judged = "smooth" if "smooth" in out else next(iter(per))
    out["fraction"] = out[judged]["fraction"]
    out["states"] = sum(out[c]["states"] for c in per)
    out["judged"] = judged
    return out


def bench_beam(quick: bool) -> dict:
    """Beam vs exhaustive on recorded states (paper scenario, smooth, reduced table in the run) at n = 10, 12;
    beam timing also at n = 16."""
    import numpy as np


    out = {}
    for n in (10, 12, 16):
        b = scaled_build(n)
        dur = 6.0 if quick else 25.0
        states = recorded_states(b, controllers=("smooth",), duration=dur, modes="reduced")
        t = mode_table(b, "full")
        gaps, ms, ms_ex, nev = [], [], [], []
        for c, p, cur in states:
            sb = select_mode(b, t, p, current=cur, controller=c, strategy="beam")
            ms.append(sb.elapsed_ms)
            nev.append(sb.n_candidates)
            if n <= 12:
                se = select_mode(b, t, p, current=cur, controller=c, strategy="exhaustive")
                ms_ex.append(se.elapsed_ms)
                gaps.append((sb.J[sb.index] - se.J[se.index]) / abs(se.J[se.index]) if not se.fallback else 0.0)
        r = {"n_modes": len(t), "states": len(states), "beam_ms_median": med(ms), "beam_ms_max": float(max(ms)),
             "evaluated_median": med(nev)}
        if gaps:
            r.update(gap_max=float(max(gaps)), gap_median=med(gaps), exhaustive_ms_median=med(ms_ex),
                     optimum_found=float(np.mean(np.asarray(gaps) <= 1e-12)))
        out[f"n{n}"] = r
    return out

