"""What the daemon does on others' behalf inside its tick: the operator's commands (validated by the
inbox, decided by the state machine, answered with the outcome) and the supervisor's calls to the mode
selector (submit, peek, take: a selector failure is counted and reported, never raised into the tick).
Mixed into `amrd.runtime.daemon.Daemon`, which owns the state and the `_event` / `_execute` /
`_controlled_stop` used here.
"""
from __future__ import annotations

import threading

import numpy as np

from amrd import payloads as pl
from amrd.control import supervisor as sv
from amrd.runtime import machine as mc
from amrd.runtime.machine import RUNNING


class DaemonCalls:
    # ================================================================ commands
    def handle_command(self, verb: str, payload: bytes | str | None = b"", timeout: float | None = None) -> bytes:
        """What the queryable calls; usable directly. When the loop runs in another thread, waits up to
        `timeout` (default 1 s) for the outcome; otherwise (lock-step, same thread) replies 'accepted'
        and the command is applied by the next tick() (amrd.runtime.inbox)."""
        if isinstance(payload, str):
            payload = payload.encode()
        res = self.inbox.submit(verb, payload if payload is not None else b"")
        wait = self._run_thread is not None and self._run_thread != threading.get_ident()
        return self.inbox.reply(res, wait, timeout)

    def _answer_now(self, verb: str) -> dict:
        return self.status() if verb == "status" else self._config_doc()["build"]

    def _facts(self, now: float) -> mc.Facts:
        r = self.reading
        return mc.Facts(has_pose=self.w is not None, pose_stale=self.pose_guard.stale(now),
                        pose_age_s=self.pose_guard.age(now),
                        feedback_ok=r is not None and bool(np.isfinite(r.phi).all()), faults=tuple(self.faults),
                        calibration_unverified=_calibration_unverified(self.build),
                        phi=tuple(r.phi.tolist()) if r is not None else (), joint_angle_max=self.build.joint_angle_max)

    def _apply_commands(self, now: float) -> None:
        for verb, args, fut in self.inbox.drain():
            try:
                dec = mc.apply_command(self.ms, verb, args, self._facts(now))
                self._execute(dec, now)
                ok, out = dec.ok, dec.out
                if ok and verb in ("start", "trajectory") and self.state == RUNNING and self.trajectory is not None:
                    out = {**out, "trajectory": self.trajectory.describe()}
            except Exception as e:
                ok, out = False, f"internal error: {type(e).__name__}: {e}"
            reply = pl.reply_ok(out) if ok else pl.reply_err(out)
            self.counters["commands_applied" if ok else "commands_refused"] += 1
            self._event("command", f"{verb}: {'ok' if ok else out}", {"verb": verb, "ok": ok, **args})
            if fut is not None and not fut.done():
                fut.set_result(reply)

    # ================================================================ the supervisor's events and selection calls
    def _supervisor_event(self, ev: sv.Event) -> None:
        """A supervisor event -> counters, the event stream, and (a stop request) the controlled stop."""
        d = dict(ev.detail)
        if ev.kind == "stop":
            self._controlled_stop(d.pop("reason"), d.pop("guard"), d)
            return
        if ev.kind == "guard":
            self.counters[f"guard_{d['guard']}"] += 1
        elif ev.kind == "mode_switch":
            self.counters["mode_switches"] += 1
        elif ev.kind == "selection_late":
            self.sel_late += 1
            self.sel_fallback = True
            d["worker"] = self.selector.worker
        self._event(ev.kind, ev.msg, d)

    def _submit(self, req: sv.SelectionRequest) -> None:
        try:
            self.selector.submit(req.k, req.prediction, req.current.copy())
        except Exception as e:
            self.counters["selection_errors"] += 1
            self._event("selection_error", f"submit: {type(e).__name__}: {e}")

    def _peek(self, k: int):
        """The selection result for t_k if it is already there (the lift sequence's early pitch commands)."""
        try:
            return self.selector.peek(k)
        except Exception as e:
            self.counters["selection_errors"] += 1
            self._event("selection_error", f"peek: {type(e).__name__}: {e}")
            return None

    def _switch(self, k: int):
        """The selection result for t_k (None if it is not there in time or the selector failed)."""
        try:
            return self.selector.take(k, wait=self.sel_wait_timeout if self.sel_wait else 0.0)
        except Exception as e:  # the selector must never take the loop down
            self.counters["selection_errors"] += 1
            self._event("selection_error", f"{type(e).__name__}: {e}")
            return None


def _calibration_unverified(build) -> bool:
    """The build has a calibration section marked verified: false (docs/commissioning.md)."""
    sec = build.raw.get("calibration")
    return sec is not None and not sec["verified"]
