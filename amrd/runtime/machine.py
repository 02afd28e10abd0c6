"""The daemon's state machine and what each command does: pure decisions, the daemon executes them.

    ms = MachineState()                                   # IDLE, servos disabled
    d = apply_command(ms, "start", {}, facts)             # -> Decision(state, ok, out, actions, transitions)
    d = fault(ms, "CAN fault: node3_feedback")            # RUNNING/STOPPED -> FAULT
    d = stop(ms, "pose stale: ...")                       # RUNNING -> STOPPED (a guard or the stop command)

States (docs/design.md §Guards):

    IDLE --start--> RUNNING --stop / guard--> STOPPED (enabled, zero rates, grounded; latched until start
    or reset);  any --estop--> ESTOP;  RUNNING/STOPPED --CAN fault--> FAULT;
    ESTOP/FAULT/STOPPED --reset--> IDLE;
    IDLE/STOPPED --home / jog--> MANUAL (servos enabled, the joints driven back by amrd.control.manual at a
    reduced rate, wheels grounded at zero) --done / stop--> IDLE, --guard--> STOPPED.

`start` needs a fresh pose, feedback from every node and no active fault (`Facts`); in ESTOP/FAULT only
`reset` (and the read-only `status`/`config`, answered before the queue) is accepted. A `trajectory`
is kept for the next start in any state, and re-anchored at the current pose while RUNNING.

Actions are data the daemon carries out in order: 'bus_estop', 'bus_reset', 'pose_rebase', 'start'
(new trajectory from the stored spec at the current pose, supervisor reset), 'retrajectory' (the
stored spec from the current pose, now), 'ground' (every axis grounded), 'manual' (the home / jog motion
begins now).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

IDLE, RUNNING, STOPPED, ESTOP, FAULT = "IDLE", "RUNNING", "STOPPED", "ESTOP", "FAULT"
MANUAL = "MANUAL"
STATES = (IDLE, RUNNING, STOPPED, ESTOP, FAULT, MANUAL)
MANUAL_VERBS = ("home", "jog")


@dataclass(frozen=True)
class MachineState:
    state: str = IDLE
    stop_reason: str = ""
    fault_reason: str = ""
    traj_spec: dict = field(default_factory=lambda: {"type": "hold"})
    manual: dict | None = None  # MANUAL: the home / jog arguments plus "verb"


@dataclass(frozen=True)
class Facts:
    """What `start` depends on, read by the daemon at the tick the command is applied."""

    has_pose: bool = False
    pose_stale: bool = True
    pose_age_s: float = float("inf")
    feedback_ok: bool = False
    faults: tuple = ()
    calibration_unverified: bool = False  # the build's calibration section says verified: false
    phi: tuple = ()  # the measured joint angles [rad] (a jog is refused when it drives one further out)
    joint_angle_max: float = float("inf")  # [rad] limits.joint_angle


@dataclass(frozen=True)
class Transition:
    """A state change: the daemon publishes it as a 'state' event and an sd_notify STATUS line."""

    old: str
    new: str
    why: str


@dataclass(frozen=True)
class Decision:
    state: MachineState
    ok: bool = True
    out: object = None  # the reply's result (dict) or, when not ok, the one-line reason (str)
    actions: tuple = ()
    transitions: tuple = ()


def _to(ms: MachineState, new: str, why: str, **changes) -> tuple[MachineState, tuple]:
    nxt = replace(ms, state=new, **changes)
    return nxt, ((Transition(ms.state, new, why),) if new != ms.state else ())


def start_blockers(facts: Facts, force: bool = False) -> str:
    """Why the robot may not start now ('' if it may). `force` (start {"force": true}) overrides only an
    unverified calibration (docs/commissioning.md), never a missing pose, feedback or a fault."""
    if facts.calibration_unverified and not force:
        return ("the build's calibration is unverified (calibration.verified: false): check it, set verified: true, "
                "or send start {\"force\": true}")
    if not facts.has_pose:
        return "no pose received"
    if facts.pose_stale:
        return f"pose stale ({facts.pose_age_s:.3f} s old)"
    if not facts.feedback_ok:
        return "no CAN feedback from every node"
    if facts.faults:
        return "faults: " + ", ".join(facts.faults)
    return ""


def apply_command(ms: MachineState, verb: str, args: dict, facts: Facts) -> Decision:
    """The effect of a validated command (amrd.payloads.parse_command) applied at a tick."""
    st = ms.state
    if verb in MANUAL_VERBS:
        return _manual(ms, verb, args, facts)
    if verb == "estop":
        nxt, tr = _to(ms, ESTOP, "e-stop command", manual=None)
        return Decision(nxt, True, {"state": ESTOP}, ("bus_estop", "ground"), tr)
    if verb == "reset":
        if st in (RUNNING, MANUAL):
            return Decision(ms, False, f"reset refused while {st}: stop first")
        nxt, tr = _to(ms, IDLE, "reset", stop_reason="", fault_reason="")
        return Decision(nxt, True, {"state": IDLE}, ("bus_reset", "pose_rebase", "ground"), tr)
    if verb == "stop":
        if st == MANUAL:
            return manual_end(ms, "stop command")
        if st != RUNNING:
            return Decision(ms, True, {"state": st})
        nxt, tr = _to(ms, STOPPED, "stop command", stop_reason="stop command")
        return Decision(nxt, True, {"state": STOPPED}, ("ground",), tr)
    if verb == "start":
        if st in (ESTOP, FAULT):
            return Decision(ms, False, f"start refused in {st}: reset first ({ms.fault_reason or 'e-stop'})")
        if st == RUNNING:
            return Decision(ms, True, {"state": st, "note": "already running"})
        if st == MANUAL:
            return Decision(ms, False, f"start refused in MANUAL: stop the {ms.manual['verb']} first")
        why = start_blockers(facts, bool(args.get("force", False)))
        if why:
            return Decision(ms, False, "start refused: " + why)
        nxt, tr = _to(ms, RUNNING, "start command", stop_reason="")
        return Decision(nxt, True, {"state": RUNNING}, ("start",), tr)
    if verb == "trajectory":
        nxt = replace(ms, traj_spec=dict(args))
        if st == RUNNING:
            return Decision(nxt, True, {"state": st}, ("retrajectory",))
        return Decision(nxt, True, {"state": st, "trajectory": dict(args), "note": "used at the next start"})
    return Decision(ms, False, f"unknown verb {verb!r}")


def _manual(ms: MachineState, verb: str, args: dict, facts: Facts) -> Decision:
    """home / jog: accepted in IDLE or STOPPED with every node answering and no fault (no pose needed)."""
    st = ms.state
    if st not in (IDLE, STOPPED):
        hint = "reset first" if st in (ESTOP, FAULT) else "stop first"
        return Decision(ms, False, f"{verb} refused in {st}: {hint}")
    if not facts.feedback_ok:
        return Decision(ms, False, f"{verb} refused: no CAN feedback from every node")
    if facts.faults:
        return Decision(ms, False, f"{verb} refused: faults: " + ", ".join(facts.faults))
    if verb == "jog" and facts.phi:
        j, rate = int(args["joint"]) - 1, float(args["rate"])
        if j < len(facts.phi) and abs(facts.phi[j]) >= facts.joint_angle_max and rate * facts.phi[j] > 0:
            return Decision(ms, False, f"jog refused: joint {j + 1} is at {facts.phi[j]:+.3f} rad, beyond the limit "
                                       f"±{facts.joint_angle_max:g} rad: jog it toward 0 (the other sign)")
    spec = {"verb": verb, **args}
    nxt, tr = _to(ms, MANUAL, f"{verb} command", manual=spec, stop_reason="")
    return Decision(nxt, True, {"state": MANUAL, verb: spec}, ("ground", "manual"), tr)


def manual_end(ms: MachineState, why: str) -> Decision:
    """The home / jog ended normally (done, or the stop command): MANUAL -> IDLE, servos disabled."""
    if ms.state != MANUAL:
        return Decision(ms)
    nxt, tr = _to(ms, IDLE, why, manual=None)
    return Decision(nxt, True, {"state": IDLE}, ("ground",), tr)


def stop(ms: MachineState, reason: str) -> Decision:
    """A controlled stop (a guard): RUNNING or MANUAL -> STOPPED with the reason latched; others unchanged."""
    if ms.state not in (RUNNING, MANUAL):
        return Decision(ms)
    nxt, tr = _to(ms, STOPPED, reason, stop_reason=reason, manual=None)
    return Decision(nxt, True, None, ("ground",), tr)


def fault(ms: MachineState, reason: str) -> Decision:
    """A fault while the servos are enabled or idle: -> FAULT (latched until reset). ESTOP stays ESTOP."""
    if ms.state in (ESTOP, FAULT):
        return Decision(ms)
    nxt, tr = _to(ms, FAULT, reason, fault_reason=reason, manual=None)
    return Decision(nxt, True, None, ("ground",), tr)


def servos_enabled(state: str) -> bool:
    """The enable bit of the commands the nodes get: RUNNING, MANUAL (home / jog), and STOPPED (held at zero)."""
    return state in (RUNNING, STOPPED, MANUAL)


__all__ = ["IDLE", "RUNNING", "STOPPED", "ESTOP", "FAULT", "MANUAL", "STATES", "MANUAL_VERBS", "manual_end", "MachineState", "Facts", "Transition",
           "Decision", "start_blockers", "apply_command", "stop", "fault", "servos_enabled"]
