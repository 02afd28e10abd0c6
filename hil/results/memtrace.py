"""`amr-hil soak --trace-memory`: what the Python heap of the daemon's process gained after the warm-up.

tracemalloc is started before the rig opens; `mark()` takes the baseline snapshot once (the soak calls it
at its first memory sample past the warm-up), `report()` takes the final one and lists the allocation
sites (file:line, innermost frames first) that grew most between the two. tracemalloc sees Python's
allocations only (numpy's buffers included, zenoh's and numba's own native ones not): a growth of the RSS
that `report()` does not account for is native (an allocator's arenas, zenoh's buffers). Tracing slows
every allocation: a traced soak is for finding what grows, not for its timing figures or its trips."""
from __future__ import annotations

import tracemalloc

FRAMES = 6  # frames kept per allocation: enough to see the caller of a container's append
TOP = 15  # sites listed


def _filtered(snap: tracemalloc.Snapshot) -> tracemalloc.Snapshot:
    return snap.filter_traces((tracemalloc.Filter(False, tracemalloc.__file__),
                               tracemalloc.Filter(False, "<frozen importlib._bootstrap>"),
                               tracemalloc.Filter(False, "<frozen importlib._bootstrap_external>")))


class MemoryTrace:
    def __init__(self, frames: int = FRAMES):
        self.frames = int(frames)
        if not tracemalloc.is_tracing():
            tracemalloc.start(self.frames)
        self.base: tracemalloc.Snapshot | None = None
        self.base_traced_kb = 0

    def mark(self) -> None:
        """The baseline, once."""
        if self.base is None:
            self.base = _filtered(tracemalloc.take_snapshot())
            self.base_traced_kb = tracemalloc.get_traced_memory()[0] // 1024

    def report(self, top: int = TOP) -> dict:
        """{traced_kb: {at_mark, end, peak}, top: [{kb, count, where: [file:line, ...]}]} (top empty without
        a baseline: the run ended before the warm-up). Stops tracing."""
        if not tracemalloc.is_tracing():
            return {"error": "tracemalloc is not tracing"}
        end_snap = _filtered(tracemalloc.take_snapshot())
        cur, peak = tracemalloc.get_traced_memory()
        out = {"traced_kb": {"at_mark": self.base_traced_kb if self.base is not None else None,
                             "end": cur // 1024, "peak": peak // 1024}, "top": []}
        if self.base is not None:
            stats = end_snap.compare_to(self.base, "traceback")
            for st in sorted(stats, key=lambda x: x.size_diff, reverse=True)[:top]:
                if st.size_diff <= 0:
                    break
                out["top"].append({"kb": round(st.size_diff / 1024, 1), "count": st.count_diff,
                                   "where": [f"{f.filename}:{f.lineno}" for f in reversed(st.traceback)]})
        tracemalloc.stop()
        return out
