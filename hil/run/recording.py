"""What a HIL run records each control period after the start: the daemon's telemetry beside the plant's
ground truth (`series`), or, when series are not kept (soak) or past `max_record` ticks, running extrema
only (`summary`: bounded memory; `collisions` counts episodes there, `collision_ticks` ticks, both of the
footprint clearance of amrd.sim.metrics).

`every_s`: a sample at most every that many seconds of motion time, on a grid (0: every period, as in lock-step).
The real-time runs record at REALTIME_EVERY_S: the truth's sample (support margin, clearance) costs a nodes' process
about 0.4 ms, which every Sync of a 1 kHz robot could not afford; the robot moves well under a millimetre in that
time, and the daemon's telemetry it records beside the truth comes at telemetry_hz (20 Hz) anyway.

`StateTap`: the daemon's telemetry as a real-time recorder takes it (the nodes' process, the in-process nodes
thread): the zenoh callback keeps the bytes only, the document is decoded when the recorder asks for it, at most
once per document that came (the Syncs do not wait on a decode the recorder never uses, and the callback
holds the interpreter lock for no decode in the nodes thread's process)."""
from __future__ import annotations

import math

import numpy as np

from amrd.sim.metrics import clearance

REALTIME_EVERY_S = 0.005  # [s]: 200 Hz, every period of the builds up to 200 Hz

SERIES = ("t", "state", "w", "w_d", "phi", "u", "lifted", "mode", "s", "V", "d_min", "obstacles", "w_true",
          "phi_true", "margin", "clearance", "lifted_true", "wire_u", "phi_dot_true", "v_head",
          "slip_lat", "slip_travel", "slip_vmax", "in_transition")


class StateTap:
    """The latest telemetry document: `on_state(sample)` (the zenoh subscriber's callback) keeps its bytes,
    `take()` decodes the bytes that came since the last call (a document that does not parse is skipped: the
    next one comes within a telemetry period) and returns the last document decoded (None: none yet);
    `clear()` forgets both (the motion begins)."""

    def __init__(self, loads):
        self.loads = loads  # amrd.payloads.loads
        self.latest = None  # the last document decoded
        self.raw = None  # the bytes of the newest document, not decoded yet

    def on_state(self, sample) -> None:
        self.raw = sample.payload.to_bytes()

    def take(self):
        b, self.raw = self.raw, None
        if b is not None:
            try:
                self.latest = self.loads(b, "state")
            except Exception:
                pass
        return self.latest

    def clear(self) -> None:
        self.raw = self.latest = None


class Recorder:
    def __init__(self, build, plant, keep_series: bool = True, max_record: int = 200_000, on_sample=None,
                 every_s: float = 0.0):
        """on_sample(doc): called with every telemetry document recorded (the MCAP tap of --report)."""
        self.build, self.plant = build, plant
        self.every_s = float(every_s)
        self._next = -math.inf  # motion time of the next sample on the grid of every_s
        self.on_sample = on_sample
        self.keep_series, self.max_record = keep_series, max_record
        self.series: dict[str, list] = {k: [] for k in SERIES}
        self.summary: dict | None = None

    def clear(self) -> None:
        for v in self.series.values():
            v.clear()
        self._next = -math.inf

    def arrays(self) -> dict:
        """The series as numpy arrays ('state' and 'obstacles' stay lists)."""
        return {k: (np.asarray(v) if k not in ("state", "obstacles") else v) for k, v in self.series.items()}

    def record(self, tau: float, doc: dict | None) -> None:
        """One sample at motion time tau: `doc` the daemon's latest telemetry document (None: none yet); none when
        tau is short of the next point of the every_s grid."""
        if self.every_s > 0.0:
            if tau < self._next - 1e-9:
                return
            self._next = (math.floor(tau / self.every_s + 1e-9) + 1) * self.every_s
        if self.on_sample is not None:
            self.on_sample(doc)
        if len(self.series["t"]) >= self.max_record or not self.keep_series:
            self._record_summary(doc)
            return
        tr = self.plant.truth()
        r = self.series
        n, nw = self.build.n, self.build.n_w
        r["t"].append(tau)
        st = doc.get("state") if doc else None
        r["state"].append(st or "?")

        def arr(key, size, default=np.nan):
            v = doc.get(key) if doc else None
            if v is None:
                return np.full(size, default)
            return np.array([default if x is None else x for x in v], dtype=float)

        r["w"].append(arr("w", 3))
        r["w_d"].append(arr("w_d", 3))
        r["phi"].append(arr("phi", n))
        r["u"].append(arr("u", n + nw, 0.0))
        r["lifted"].append(np.array(doc.get("lifted") if doc and doc.get("lifted") else [False] * n, dtype=bool))
        r["mode"].append(int(doc.get("mode", 0)) if doc else 0)
        for k in ("s", "V", "d_min"):
            v = doc.get(k) if doc else None
            r[k].append(np.nan if v is None else float(v))
        r["obstacles"].append(tr.obstacles.copy())
        r["w_true"].append(tr.w)
        r["phi_true"].append(tr.phi)
        r["margin"].append(tr.margin)
        r["clearance"].append(tr.clearance)
        r["lifted_true"].append(tr.lifted.copy())
        r["wire_u"].append(np.concatenate((self.plant.yaw_cmd, self.plant.wheel_cmd)))
        r["phi_dot_true"].append(self.plant.phi_dot())
        v = self.plant.head.velocity
        r["v_head"].append(math.hypot(v.x, v.y))
        sl = self.plant.take_slip_sample()
        r["slip_lat"].append(sl["lateral_m"])
        r["slip_travel"].append(sl["travel_m"])
        r["slip_vmax"].append(sl["lat_speed_max"])
        r["in_transition"].append(sl["transition"])

    def _record_summary(self, doc: dict | None) -> None:
        tr = self.plant.truth()
        if self.summary is None:
            self.summary = {"clearance_min": math.inf, "collisions": 0, "collision_ticks": 0, "in_coll": False,
                            "margin_min": math.inf, "violations": 0, "err_max": 0.0}
        s = self.summary
        # the footprint clearance of amrd.sim.metrics (what the series' metrics count), one tick at a time
        cl = float(clearance(self.build, tr.w, tr.phi, tr.obstacles[None], self.plant.obstacle_radii())[0])
        s["clearance_min"] = min(s["clearance_min"], cl)
        c = cl < 0
        s["collision_ticks"] += c
        running = bool(doc and doc.get("state") == "RUNNING")
        if c and not s["in_coll"]:
            s["collisions"] += 1
            if not running:
                s["collisions_not_running"] = s.get("collisions_not_running", 0) + 1
        s["in_coll"] = c
        if running:
            s["margin_min"] = min(s["margin_min"], tr.margin)
            s["violations"] += tr.margin <= 0
            if doc.get("w_d"):
                s["err_max"] = max(s["err_max"], math.hypot(tr.w[0] - doc["w_d"][0], tr.w[1] - doc["w_d"][1]))
