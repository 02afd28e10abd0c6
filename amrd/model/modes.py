"""Modes: sets of lifted wheel axes, their row masks T_sigma, admissibility (24) and singularity.

A mode is a boolean vector `lifted` (n,). Lifting an axis removes its axis row and the rows of
its active wheels (eq 15); T_sigma is kept as a boolean row mask (m,) = (n+n_w,), never as a matrix.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from amrd.build.config import Build


def row_mask(build: Build, lifted: np.ndarray) -> np.ndarray:
    """T_sigma as a mask: lifted (..., n) bool -> grounded rows (..., n+n_w) bool (eq 15)."""
    lifted = np.asarray(lifted, dtype=bool)
    return np.concatenate((~lifted, ~lifted[..., build.wheel_axis]), axis=-1)


def n_rows(build: Build, lifted: np.ndarray) -> np.ndarray:
    """n + n_w - m_sigma - a_sigma: the rows left in A_sigma. (...,)"""
    return row_mask(build, lifted).sum(axis=-1)


def enumerate_modes(build: Build) -> np.ndarray:
    """Every mode satisfying the row count (24), all-grounded first. -> (N_m, n) bool.

    Counts: one active wheel per axis 2^n-(n+1); two per axis 2^n-1; snake 2^n-1-n-n(n-1)/2.
    Order: by number of lifted axes, then lexicographically by the lifted set.
    """
    n = build.n
    if n > 20:
        raise ValueError(f"full enumeration of 2^{n} modes refused (n = {n} > 20); use a non-enumerating selector")
    bits = ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)  # lifted sets
    ok = n_rows(build, bits) >= 3  # eq (24)
    modes = bits[ok]
    key = np.lexsort(tuple((~modes[:, i]) for i in reversed(range(n))) + (modes.sum(axis=1),))
    return modes[key]


def modes_from_sets(build: Build, sets) -> np.ndarray:
    """Lifted-axis index sets (0-based) -> (N, n) bool."""
    out = np.zeros((len(sets), build.n), dtype=bool)
    for k, s in enumerate(sets):
        out[k, list(s)] = True
    return out


@dataclass(frozen=True, eq=False)
class ModeTable:
    """The candidate modes of a build: `lifted` (N, n) bool, `rows` (N, n+n_w) bool, both read-only; mode 0 is all
    grounded."""

    lifted: np.ndarray
    rows: np.ndarray
    kind: str

    def __post_init__(self):
        for a in (self.lifted, self.rows):  # shared by every state and command that names a mode: never written
            a.setflags(write=False)

    def __len__(self) -> int:
        return int(self.lifted.shape[0])

    def index_of(self, lifted: np.ndarray) -> int:
        """Index of a lifted set in the table, or -1."""
        hit = np.flatnonzero((self.lifted == np.asarray(lifted, dtype=bool)).all(axis=1))
        return int(hit[0]) if hit.size else -1

    @cached_property
    def codes(self) -> np.ndarray:
        """Bit code of every mode (bit i set = axis i lifted), (N,) int64."""
        return self.lifted.astype(np.int64) @ (np.int64(1) << np.arange(self.lifted.shape[1], dtype=np.int64))

    @cached_property
    def _code_order(self) -> np.ndarray:
        return np.argsort(self.codes, kind="stable")

    def lookup(self, codes: np.ndarray) -> np.ndarray:
        """Table indices of bit codes (see `codes`), -1 where the code is not in the table. Vectorised."""
        codes = np.asarray(codes, dtype=np.int64)
        order = self._code_order
        sc = self.codes[order]
        pos = np.minimum(np.searchsorted(sc, codes), len(sc) - 1)
        return np.where(sc[pos] == codes, order[pos], -1)

    def label(self, i: int) -> str:
        """Human-readable name: lifted axes 1-based, e.g. 'lift{3,4}' or 'grounded'; made once per mode (the
        tick names its modes in the events of a switch)."""
        s = self._labels.get(i)
        if s is None:
            ax = np.flatnonzero(self.lifted[i]) + 1
            s = self._labels[i] = "grounded" if ax.size == 0 else "lift{" + ",".join(map(str, ax.tolist())) + "}"
        return s

    @cached_property
    def _labels(self) -> dict:
        return {}


def mode_table(build: Build, kind: str | None = None) -> ModeTable:
    """The build's reduced table, the full enumeration, or the one all-grounded mode (kind 'reduced' |
    'full' | 'grounded'; default from the build). 'grounded' runs the same controller without ever lifting:
    the reference the avoidance of the other tables is measured against."""
    kind = kind or build.mode_table
    if kind == "grounded":
        lifted = np.zeros((1, build.n), dtype=bool)
    elif kind == "full":
        lifted = enumerate_modes(build)
    elif kind == "reduced":
        lifted = modes_from_sets(build, build.reduced_modes)
        ok = n_rows(build, lifted) >= 3
        if not ok.all():
            bad = [build.reduced_modes[i] for i in np.flatnonzero(~ok)]
            raise ValueError(f"modes.reduced: {[[a + 1 for a in s] for s in bad]} leave fewer than 3 constraint rows (eq 24)")
        g = np.flatnonzero(~lifted.any(axis=1))
        order = np.concatenate((g[:1], np.setdiff1d(np.arange(len(lifted)), g[:1])))
        lifted = lifted[order]
    else:
        raise ValueError(f"unknown mode table {kind!r}, expected 'reduced', 'full' or 'grounded'")
    return ModeTable(lifted=lifted, rows=row_mask(build, lifted), kind=kind)


def gram(A: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A_sigma with the lifted rows zeroed, and its 3x3 Gram matrix A_sigma^T A_sigma. (..., m, 3), (..., 3, 3)"""
    Am = A * rows[..., :, None]
    return Am, Am.swapaxes(-1, -2) @ Am


def singularity_from_gram(G: np.ndarray) -> np.ndarray:
    """s = sqrt(lambda_min / lambda_max) of the Gram matrix A_sigma^T A_sigma. (...,)"""
    lam = np.linalg.eigvalsh(G)
    return np.sqrt(np.maximum(lam[..., 0], 0.0) / np.maximum(lam[..., -1], 1e-300))


def singularity(A: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """s = sigma_min / sigma_max of A_sigma (paper §4.2); 0 when rank deficient.

    A (..., m, 3), rows (..., m) bool -> (...,). Masked rows are zeroed, which leaves the
    singular values of A_sigma unchanged; uses the 3x3 Gram matrix's eigenvalues.
    """
    return singularity_from_gram(gram(A, rows)[1])


def practical(build: Build, lifted: np.ndarray, current: np.ndarray | None) -> np.ndarray:
    """The build's practicality rules (selection.practicality) -> (N,) bool.

    max_lifted: at most that many axes lifted; liftable: only these axes (1-based) may lift;
    max_changed: at most that many axes change state from the current mode.
    """
    pr = build.selection.practicality
    ok = np.ones(lifted.shape[0], dtype=bool)
    if pr.max_lifted is not None:
        ok &= lifted.sum(axis=1) <= pr.max_lifted
    if pr.liftable is not None:
        allowed = np.zeros(build.n, dtype=bool)
        allowed[[a - 1 for a in pr.liftable]] = True
        ok &= ~(lifted & ~allowed).any(axis=1)
    if pr.max_changed is not None and current is not None:
        ok &= (lifted != np.asarray(current, dtype=bool)).sum(axis=1) <= pr.max_changed
    return ok


__all__ = ["row_mask", "n_rows", "enumerate_modes", "modes_from_sets", "ModeTable", "mode_table", "singularity", "gram", "singularity_from_gram", "practical"]
