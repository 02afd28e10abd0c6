"""The loop bench's verdict by a sequential rule (pure): ABBA pairs are added until the bootstrap confidence
interval of each judged figure lies wholly on one side of its threshold, or a maximum number of pairs is
reached, in which case the verdict is UNDECIDED (reported, not PASS).

  ci = bootstrap_ci(pairs, stat)          percentile bootstrap over the pairs (resampled with replacement)
  verdict(ci, threshold, strict)          "PASS" | "FAIL" | None (the interval straddles the threshold)
  seq = Sequential(LOOP_CHECKS, min_pairs, max_pairs); seq.update(pairs) -> all decided?; seq.result()
  runs = run_sequential(run_pair, seq)    runs pairs (ABBA order) until seq is decided or at max_pairs

A pair is (active ratio, inactive ratio, active in-run change): each run's loop p99 / cyclictest p99 over the
same window, and the active run's `loop_stats.in_selection` change (its p99 over the p99 of its ticks away from
the selection's work - 1; NaN when the run has none). The judged figures (`LOOP_CHECKS`; the rule runs pairs
until both are decided):
  vs_cyclictest     median of the active ratios                      PASS when the CI is <= 1.5
  selection_in_run  median of the active runs' in-run changes        PASS when the CI is < +10 %
and, reported with its interval over all the pairs run but not judged (`REPORTED_CHECKS`):
  selection_change  median active / median inactive ratio - 1
The selection's effect is judged within each run: the ticks around its work against the other ticks of the
same run, under the same host state. Between runs of the same condition this VM's loop p99 / cyclictest p99
spreads over a factor of 8 (0.42..3.65 at 500 Hz, docs/performance.md), so the between-run comparison's
interval on 16 pairs is about +-46 %, too wide to decide +10 % either way; it stays in the report.
A check's verdict is the first one its interval gives (from min_pairs on); later pairs, run for the other
check, do not change it. The look after every pair makes the interval's coverage nominal only: the
level is per look, not for the whole sequence.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from amrd.bench.common import TARGETS

LEVEL = 0.90
N_BOOT = 2000
SEED = 16  # the bootstrap's own draw: the same runs always give the same interval
MIN_PAIRS, MAX_PAIRS = 4, 16
UNDECIDED = "UNDECIDED"


def stat_vs_cyclictest(p: np.ndarray) -> np.ndarray:
    """p: (..., n, 2 or 3) pairs -> median of the active ratios over the last-but-one axis."""
    return np.median(p[..., 0], axis=-1)


def stat_selection_change(p: np.ndarray) -> np.ndarray:
    return np.median(p[..., 0], axis=-1) / np.median(p[..., 1], axis=-1) - 1.0


def stat_selection_in_run(p: np.ndarray) -> np.ndarray:
    """p: (..., n, 3) pairs -> median of the active runs' in-run changes (NaN where no pair has one)."""
    if p.shape[-1] < 3:
        return np.full(p.shape[:-2], np.nan)
    c = p[..., 2]
    none = np.isnan(c).all(axis=-1)
    return np.where(none, np.nan, np.nanmedian(np.where(none[..., None], 0.0, c), axis=-1))


# name -> (statistic, threshold, strict: PASS needs the interval below the threshold, not merely at it)
LOOP_CHECKS: dict[str, tuple[Callable, float, bool]] = {
    "vs_cyclictest": (stat_vs_cyclictest, TARGETS["loop_vs_cyclictest_p99"], False),
    "selection_in_run": (stat_selection_in_run, TARGETS["loop_selection_p99_change"], True),
}
# reported with an interval over every pair run, not judged (the module docstring says why)
REPORTED_CHECKS: dict[str, tuple[Callable, float, bool]] = {
    "selection_change": (stat_selection_change, TARGETS["loop_selection_p99_change"], True),
}


def bootstrap_ci(pairs, stat: Callable, level: float = LEVEL, n_boot: int = N_BOOT, seed: int = SEED) -> dict:
    """{estimate, lo, hi, level, pairs} of `stat` over `pairs` [(active, inactive), ...]."""
    p = np.asarray(pairs, dtype=float)
    n = p.shape[0] if p.ndim == 2 else 0
    est = float(stat(p)) if n else math.nan
    if not math.isfinite(est):
        return {"estimate": None, "lo": None, "hi": None, "level": level, "pairs": n}
    rng = np.random.default_rng(seed)
    boot = stat(p[rng.integers(0, n, size=(int(n_boot), n))])
    boot = boot[np.isfinite(boot)]
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(boot, (a, 1.0 - a))
    return {"estimate": est, "lo": float(lo), "hi": float(hi), "level": level, "pairs": n}


def verdict(ci: dict, threshold: float, strict: bool) -> str | None:
    """PASS when the interval is wholly on the good side of the threshold, FAIL when wholly on the other."""
    lo, hi = ci["lo"], ci["hi"]
    if lo is None:
        return None
    if (hi < threshold) if strict else (hi <= threshold):
        return "PASS"
    if (lo >= threshold) if strict else (lo > threshold):
        return "FAIL"
    return None


class Sequential:
    def __init__(self, checks: dict = LOOP_CHECKS, min_pairs: int = MIN_PAIRS, max_pairs: int = MAX_PAIRS,
                 reported: dict = REPORTED_CHECKS):
        self.checks = checks
        self.reported = reported
        self.pairs: list = []
        self.max_pairs = max(1, int(max_pairs))
        self.min_pairs = max(1, min(int(min_pairs), self.max_pairs))
        self.decided: dict[str, dict] = {}
        self.last: dict[str, dict] = {}

    def update(self, pairs) -> bool:
        """Look at the pairs so far; True when every check has its verdict."""
        n = len(pairs)
        self.pairs = list(pairs)
        for name, (stat, thr, strict) in self.checks.items():
            if name in self.decided:
                continue
            ci = bootstrap_ci(pairs, stat)
            self.last[name] = ci
            v = verdict(ci, thr, strict) if n >= self.min_pairs else None
            if v is not None:
                self.decided[name] = {**ci, "verdict": v, "threshold": thr}
        return len(self.decided) == len(self.checks)

    def result(self) -> dict:
        """{"checks": {check: {verdict, estimate, lo, hi, level, pairs, threshold}}, "reported": the same for
        the reported checks over every pair run, each verdict for information}; a judged check without a
        verdict is UNDECIDED with its last interval."""
        out = {}
        for name, (_, thr, _) in self.checks.items():
            out[name] = self.decided.get(name) or {**self.last.get(name, bootstrap_ci([], None)), "verdict": UNDECIDED,
                                                   "threshold": thr}
        rep = {}
        for name, (stat, thr, strict) in self.reported.items():
            ci = bootstrap_ci(self.pairs, stat)
            rep[name] = {**ci, "verdict": verdict(ci, thr, strict) or UNDECIDED, "threshold": thr}
        return {"checks": out, "reported": rep, "min_pairs": self.min_pairs, "max_pairs": self.max_pairs}


def pairs_of(runs: list[dict]) -> list[tuple[float, float, float]]:
    """(active ratio, inactive ratio, active in-run change or NaN) of each complete pair of consecutive runs
    with both ratios."""
    out = []
    for i in range(0, len(runs) - 1, 2):
        p = (runs[i], runs[i + 1])
        a = next((r for r in p if r["active"]), None)
        b = next((r for r in p if not r["active"]), None)
        if a is None or b is None:
            continue
        ra, rb = a.get("ratio_p99_vs_cyclictest"), b.get("ratio_p99_vs_cyclictest")
        if ra is not None and rb:
            ins = a.get("in_selection") or {}
            ca = ins.get("change")
            out.append((float(ra), float(rb), math.nan if ca is None else float(ca)))
    return out


def run_sequential(run: Callable[[bool], dict], seq: Sequential) -> list[dict]:
    """Runs pairs in ABBA order (pair k even: inactive, active; odd: active, inactive) until `seq` has every
    verdict (looked at from min_pairs on) or max_pairs were run. `run(active)` -> one run's figures."""
    runs: list[dict] = []
    for k in range(seq.max_pairs):
        for active in ((False, True) if k % 2 == 0 else (True, False)):
            runs.append(run(active))
        if seq.update(pairs_of(runs)):
            break
    return runs


__all__ = ["LEVEL", "N_BOOT", "MIN_PAIRS", "MAX_PAIRS", "UNDECIDED", "LOOP_CHECKS", "REPORTED_CHECKS", "bootstrap_ci", "verdict",
           "Sequential", "pairs_of", "run_sequential"]
