"""What the daemon shows of its rooms' state (the state machine's, the intake's, the supervisor's) and the
documents it answers with (`stats`, `status`, the build's config): read-only views, mixed into
`amrd.runtime.daemon.Daemon`, which owns the attributes read here (ms, intake, sup, selector, loop, the rings,
the tick split, counters).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from amrd.runtime import telemetry as tm
from amrd.runtime.loop import Ring


class DaemonViews:
    # ================================================================ views of the rooms' state
    @property
    def selector_worker(self) -> str:
        return self.selector.worker

    @property
    def state(self) -> str:
        return self.ms.state

    @property
    def stop_reason(self) -> str:
        return self.ms.stop_reason

    @property
    def fault_reason(self) -> str:
        return self.ms.fault_reason

    @property
    def traj_spec(self) -> dict:
        return self.ms.traj_spec

    @property
    def pose_guard(self):
        return self.intake.guard

    @property
    def w(self):
        return self.intake.w

    @property
    def pose_seq(self):
        return self.intake.pose_seq

    @property
    def obstacles(self):
        return self.intake.obstacles

    @property
    def obstacle_vel(self):
        return self.intake.obstacle_vel

    @property
    def mode(self) -> int:
        return self.sup.mode

    @mode.setter
    def mode(self, i: int) -> None:
        self.sup = replace(self.sup, mode=int(i))

    @property
    def lifted(self) -> np.ndarray:
        return self.sup.lifted

    @lifted.setter
    def lifted(self, v) -> None:
        self.sup = replace(self.sup, lifted=np.asarray(v, dtype=bool))

    @property
    def k(self) -> int:
        return self.sup.k

    @property
    def _submitted(self) -> int:
        return self.sup.submitted

    @property
    def u(self) -> np.ndarray:
        return self.sup.u

    @property
    def u_scale(self) -> float:
        return self.sup.u_scale

    @property
    def w_dot(self) -> np.ndarray:
        return self.sup.w_dot

    @property
    def feedback_age(self) -> Ring:
        """The bus port's feedback age [s] (amrd.runtime.ports: its Ring, filled on the loop thread once per read
        that took a frame); an empty Ring for a port without one."""
        fa = getattr(self.bus, "feedback_age", None)
        return fa if isinstance(fa, Ring) else Ring(1)

    # ================================================================ documents
    @property
    def stats(self) -> dict:
        ls = self.loop.stats()
        return {
            "ticks": self.ticks,
            "overruns": ls["overruns"],
            "skipped": ls["skipped"],
            "lateness_us": ls["lateness_us"],
            "loop_stall_max_ms": self.loop_stall_max * 1e3,
            "tick_us": self.tick_ring.stats(1e6),
            "pose_to_can_us": self.pose_to_can.stats(1e6),
            "feedback_age_us": self.feedback_age.stats(1e6),
            "tick_split_us": self.split.stats(kinds=True),
            "missed": self.tail.report(),  # every missed period: wake-up or tick, phase, tags (amrd.runtime.tail)
            "selection": {"count": self.sel_count, "late": self.sel_late, "last_ms": self.sel_last_ms,
                          "worker": self.selector.worker, "worker_state": self.selector.worker_state,
                          "worker_lost": self.selector.lost, "worker_restarts": self.selector.restarts},
            "counters": dict(self.counters),
        }

    def status(self) -> dict:
        return tm.status_doc(self, self.clock.now())

    def node_table(self, now: float) -> list:
        """Per node what the bus port knows (state, protocol version, heartbeat / feedback age, errors, bus)."""
        fn = getattr(self.bus, "node_table", None)
        try:
            return fn(now) if fn is not None else []
        except Exception as e:  # a view: never the caller's failure
            return [{"error": f"{type(e).__name__}: {e}"}]

    def _config_doc(self) -> dict:
        return tm.config_doc(self.build)
