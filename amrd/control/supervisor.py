"""The supervisor: the one guarded controller around the control law, shared by the daemon, `amrd sim`
and `hil/run/direct` (docs/design.md §Guards, §Architecture).

    ctx = Context.from_build(build)                    # constants: build, mode table, controller, limits
    state = initial_state(ctx)                         # all grounded, k = 0
    k = switch_due(ctx, state, t)                      # t_k crossed this tick: the shell fetches its selection
    cmd, state, events = supervise(ctx, state, TickInputs(t, w, phi, obstacles, ..., selection=result_or_None))
    cmd.request                                        # a selection to start now (k, Prediction, current lifted)

Pure: `supervise` is a function of (context, state, inputs) returning (command, next state, events); no
clock, no I/O, no callbacks, nothing mutated. The shells move data: the daemon reads CAN / zenoh, calls it,
turns the events into its counters, event stream and state machine (a stop request -> STOPPED), writes CAN;
the simulator integrates the kinematic model with `cmd.u` and `cmd.w_dot`; `hil/run/direct` drives the plant.

One tick at control time t (seconds since start), in this order:
  1. feedback     phi (n,) not finite                       -> stop (guard 'feedback')
     pose         w (3,) not finite                         -> stop (guard 'nonfinite')
  2. joint limit  max |phi_i| > limits.joint_angle          -> stop (guard 'joint_limit')
  3. switching    k = floor(t / dT): when k passes state.k, the selection result for t_k (eq 27) becomes the
                  mode; None (not there in time) keeps the current mode one more period (event
                  'selection_late'); a fallback result (nothing admissible: all grounded) is reported
                  ('selection_fallback'). The first interval [t_0, t_1) runs all grounded: its selection
                  would have to start before the start.
  4. control law  eq (21) (smooth) or (17) (previous) in the mode's rows (`control_step`)
  5. stability    something lifted and the CoG margin of the measured (w, phi) with the mode's grounded
                  axes <= stability.margin_m -> every axis grounded at once, law recomputed (event 'guard')
  6. singularity  s = sigma_min / sigma_max of A_sigma < safety.singularity_min -> all grounded, law
                  recomputed (event 'guard'); still singular all grounded -> stop (guard 'singularity')
  7. non-finite u -> stop (guard 'nonfinite')
  8. rate limits  the WHOLE u scaled by one factor in (0, 1] so that |phi_dot| <= limits.joint_rate and
                  |rho_dot| <= limits.wheel_rate: A_sigma w_dot = B_sigma u (eq 16) is linear and
                  homogeneous, so the scaled u keeps the constraints with w_dot scaled alike (event
                  'rate_limit' when a limited stretch begins)
  9. selection    at t >= t_{k+1} - realtime.selection_lead_s, once per k: the state predicted to t_{k+1}
                  (`predict_state`) goes out as `cmd.request`.
 10. pitch        `cmd.pitch`, the lift requests to the servos, from the lift sequence (control.lift_sequence,
                  amrd.control.lift_sequence): with 'centred', in the window [t_{k+1} - T_p/2, t_{k+1})
                  (`pitch_window`) and once the shell has the selection result for t_{k+1}
                  (TickInputs.next_selection), each axis that changes is commanded T_p/2 early, so that its
                  support changes when the rows do (T_p = limits.pitch_transition_s). An early lift is
                  skipped when the measured state would not be stable with both modes' lifted axes up
                  (decided every tick; event 'lift_sequence' once per window), and nothing moves early on a
                  tick a guard grounded the robot.
                  `cmd.lifted` stays the mode whose rows the law uses.
A stop returns zero rates, every axis grounded, and the next state grounded; the daemon latches STOPPED.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from amrd.build import calibration
from amrd.build.config import Build
from amrd.model.modes import ModeTable, mode_table
from amrd.control.lift_sequence import lead_time, window_commands
from amrd.control.selection import Prediction
from amrd.control.step import control_step, support_margin

_EPS_T = 1e-9  # [s] tolerance of the switching and submit instants against the tick's time (float rounding)


def _ro(a, dtype=float) -> np.ndarray:
    """A read-only array: shared as is when it is read-only already, else a read-only copy."""
    if isinstance(a, np.ndarray) and not a.flags.writeable and a.dtype == dtype:
        return a
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


def _num(x):
    """JSON-safe float for event details (inf / nan -> None)."""
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class Context:
    """The constants of a run: the build, its mode table and controller, and the limits the guards use."""

    build: Build
    table: ModeTable
    controller: str
    dT: float  # [s] switching period (t_k = k dT)
    lead: float  # [s] the selection for t_k starts at t_k - lead (realtime.selection_lead_s)
    joint_rate_max: float  # [rad/s] limits.joint_rate
    wheel_rate_max: float  # [rad/s] limits.wheel_rate
    joint_angle_max: float  # [rad] limits.joint_angle
    singularity_min: float  # safety.singularity_min
    stability_on: bool  # stability.enabled
    stability_margin_m: float  # [m] stability.margin_m
    lift_sequence: str = "at_switch"  # control.lift_sequence
    pitch_transition_s: float = 0.15  # [s] T_p, limits.pitch_transition_s
    lift_lead: float = 0.0  # [s] how long before t_k the changing axes are commanded (lift_sequence.lead_time)
    node_ids: tuple = ()  # CAN node id driving segment i (amrd.build.calibration), to name it in a guard event

    @classmethod
    def from_build(cls, build: Build, table: ModeTable | None = None, controller: str | None = None,
                   modes: str | None = None) -> "Context":
        """The build's values; `table` (or the table kind `modes`) and `controller` override the build's."""
        lead = float(build.realtime.selection_lead_s)
        if not lead < build.dT:
            raise ValueError(f"realtime.selection_lead_s = {lead} must be < control.dT = {build.dT}")
        st = build.stability
        seq, T_p = str(build.control.lift_sequence), float(build.pitch_transition_s)
        return cls(build=build, table=table if table is not None else mode_table(build, modes),
                   controller=controller or build.controller, dT=float(build.dT), lead=lead,
                   joint_rate_max=float(build.joint_rate_max), wheel_rate_max=float(build.wheel_rate_max),
                   joint_angle_max=float(build.joint_angle_max),
                   singularity_min=float(build.safety.singularity_min),
                   stability_on=bool(st.enabled), stability_margin_m=float(st.margin_m),
                   lift_sequence=seq, pitch_transition_s=T_p, lift_lead=lead_time(seq, T_p),
                   node_ids=tuple(calibration.from_build(build).node_ids))


@dataclass(frozen=True, eq=False)
class State:
    """What the supervisor carries from one tick to the next.

    mode: index into the table; lifted (n,) bool: the lifted axes (the table's row of `mode`, unless a
    caller set them apart); k: the current switching interval [t_k, t_{k+1}); submitted: the highest k whose
    selection was requested (0: the first interval needs none); u_scale: the last rate-limit factor;
    u (m,) = [phi_dot, rho_dot] and w_dot (3,): the last command and the head velocity it gives (scaled);
    lift_skip_reported: the highest k whose skipped early lift was reported (one 'lift_sequence' event per
    window, however many of its ticks skip). Arrays are read-only copies.
    """

    mode: int
    lifted: np.ndarray
    k: int = 0
    submitted: int = 0
    u_scale: float = 1.0
    u: np.ndarray = None
    w_dot: np.ndarray = None
    lift_skip_reported: int = 0

    def __post_init__(self):
        object.__setattr__(self, "lifted", _ro(self.lifted, bool))
        object.__setattr__(self, "u", _ro(self.u if self.u is not None else ()))
        object.__setattr__(self, "w_dot", _ro(self.w_dot if self.w_dot is not None else np.zeros(3)))


def initial_state(ctx: Context) -> State:
    """At the start: all grounded (mode 0), k = 0, no selection pending, zero input."""
    return State(mode=0, lifted=np.zeros(ctx.build.n, dtype=bool), u=np.zeros(ctx.build.m))


def grounded(ctx: Context, state: State) -> State:
    """The same state with every axis grounded (mode 0)."""
    return replace(state, mode=0, lifted=np.zeros(ctx.build.n, dtype=bool))


def at_rest(ctx: Context, state: State) -> State:
    """Grounded with zero input and no rate limiting: the state while the robot is not under control."""
    return replace(grounded(ctx, state), u=np.zeros(ctx.build.m), u_scale=1.0, w_dot=np.zeros(3))


@dataclass(frozen=True)
class TickInputs:
    """One tick's inputs. t [s] since start; w (3,) measured head pose; phi (n,) measured joint angles;
    obstacles / obstacle_vel (k, 2) positions and velocities; obstacle_age [s] since the obstacle sample
    (the prediction extrapolates over it); trajectory: t -> (w_d (3,), wd_dot (3,)); selection: the
    result for t_k when `switch_due` returned k (any object with index, fallback, reason, elapsed_ms),
    None when it did not arrive in time; ignored on other ticks. obstacle_radius (k,): the obstacles'
    radii, d_i measured to their edge (control.cost)."""

    t: float
    w: np.ndarray
    phi: np.ndarray
    obstacles: np.ndarray
    obstacle_vel: np.ndarray
    trajectory: object
    obstacle_age: float = 0.0
    selection: object = None
    next_selection: object = None  # the result for t_{k+1} once the shell has it (see `pitch_window`), else None
    obstacle_radius: np.ndarray | None = None  # (k,) [m]; None: point obstacles (d_i to the centre)


def tick_inputs(t: float, w, phi, obstacles, obstacle_vel, trajectory, obstacle_age: float = 0.0, selection=None,
                next_selection=None, obstacle_radius=None) -> TickInputs:
    """`TickInputs(...)` in the field order, without the frozen dataclass's per-field object.__setattr__ (the
    daemon builds one every tick)."""
    x = object.__new__(TickInputs)
    x.__dict__.update(t=t, w=w, phi=phi, obstacles=obstacles, obstacle_vel=obstacle_vel, trajectory=trajectory,
                      obstacle_age=obstacle_age, selection=selection, next_selection=next_selection,
                      obstacle_radius=obstacle_radius)
    return x


@dataclass(frozen=True)
class SelectionRequest:
    """Start the selection for t_k now: the Prediction of the state at t_k and the lifted axes (n,) bool
    the practicality rules compare against."""

    k: int
    prediction: Prediction
    current: np.ndarray


@dataclass(frozen=True, eq=False)
class Command:
    """The tick's output. u (m,) = [phi_dot, rho_dot] after the rate-limit scaling (zero on a stop);
    lifted (n,) bool; enable: servos enabled; stop: '' or why the robot must stop (guard names the guard);
    the StepResult figures of the law actually applied: s, V, d_min [m], kappa, margin [m] (inf when not
    computed: nothing lifted or stability off), w_dot (3,) (scaled like u), w_d (3,); u_scale in (0, 1];
    k and t_k of the current interval; switched: t_k was crossed this tick; request: the selection to start;
    pitch (n,) bool: the lift requests to send (the lift sequence: `lifted`, or the next mode's early)."""

    u: np.ndarray
    lifted: np.ndarray
    pitch: np.ndarray = None
    enable: bool = True
    stop: str = ""
    guard: str = ""
    s: float = math.nan
    V: float = math.nan
    d_min: float = math.nan
    kappa: float = math.nan
    margin: float = math.inf
    w_dot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    w_d: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    u_scale: float = 1.0
    k: int = 0
    t_k: float = 0.0
    switched: bool = False
    request: SelectionRequest | None = None

    def __post_init__(self):
        if self.pitch is None:
            object.__setattr__(self, "pitch", self.lifted)

    @property
    def stopped(self) -> bool:
        return bool(self.stop)


@dataclass(frozen=True)
class Event:
    """Something the shell reports. kind: 'guard' (a grounding trip: detail guard = 'stability' |
    'singularity'), 'stop' (detail guard, reason), 'mode_switch', 'rate_limit', 'selection_late',
    'selection_fallback'. msg: one line; detail: JSON-safe dict."""

    kind: str
    msg: str
    detail: dict = field(default_factory=dict)


def rate_limit_scale(u: np.ndarray, n: int, joint_rate: float, wheel_rate: float) -> float:
    """The one factor in (0, 1] that brings |phi_dot| = |u[:n]| <= joint_rate and |rho_dot| = |u[n:]| <=
    wheel_rate. u (m,) finite (the supervisor's step 7 stops on a non-finite u first)."""
    return _scale_of(u.tolist(), n, joint_rate, wheel_rate)


def _scale_of(a: list, n: int, joint_rate: float, wheel_rate: float) -> float:
    """`rate_limit_scale` of u as a list of Python floats (two maxima of ~12 values, no numpy reductions)."""
    jp = max(map(abs, a[:n])) if n else 0.0
    wp = max(map(abs, a[n:])) if len(a) > n else 0.0
    if jp <= joint_rate and wp <= wheel_rate:
        return 1.0
    s = min(1.0, joint_rate / jp if jp > joint_rate else 1.0, wheel_rate / wp if wp > wheel_rate else 1.0)
    # the limits are hard bounds: round the factor down until the scaled peaks do not exceed them
    for _ in range(4):
        if jp * s > joint_rate or wp * s > wheel_rate:
            s = math.nextafter(s, 0.0)
    return s


def _finite(a: list) -> bool:
    """Every value of the list finite: one sum (a NaN or an infinity makes it non-finite); only a sum that
    overflowed from finite values is looked at value by value."""
    return math.isfinite(sum(a)) or all(map(math.isfinite, a))


def switch_due(ctx: Context, state: State, t: float) -> int | None:
    """k when the tick at t is the first one at or after t_k = k dT with k > state.k (the shell then fetches
    the selection result for k and passes it in TickInputs.selection), else None."""
    k = int(math.floor(t / ctx.dT + _EPS_T))
    return k if k > state.k else None


def pitch_window(ctx: Context, state: State, t: float) -> int | None:
    """k+1 when the tick at t lies in [t_{k+1} - lift_lead, t_{k+1}), where the lift sequence needs the
    selection result for t_{k+1} (the shell then passes it, if it has it, as TickInputs.next_selection)."""
    if ctx.lift_lead <= 0.0:
        return None
    nxt = state.k + 1
    t_next = nxt * ctx.dT
    return nxt if t_next - ctx.lift_lead - _EPS_T <= t < t_next else None


_PLAN_MEMO: list = [None]  # (ctx, lifted, next index, plan): the window's plan, the same on each of its ticks


def _pitch_plan(ctx: Context, st: State, t: float, nxt_sel):
    """Step 10's lift requests before the guards: (pitch (n,) bool, the axes that go up early, the union of both
    modes' lifted axes when an axis goes up early and stability is on, else None), read-only, or None outside the
    window / without the next result. Known before the law, so that the early-lift check's margin comes from the
    law's own compiled call. Inside the window the plan depends on the two modes only (lift_sequence.
    window_commands): it is made on the window's first tick and kept for the next ones (one memo, replaced whole:
    the same result, without a dozen small numpy calls a tick)."""
    if nxt_sel is None or pitch_window(ctx, st, t) is None:
        return None
    idx = int(nxt_sel.index)
    memo = _PLAN_MEMO[0]
    if memo is not None and memo[0] is ctx and memo[1] is st.lifted and memo[2] == idx:
        return memo[3]
    pitch = window_commands(st.lifted, ctx.table.lifted[idx], ctx.lift_sequence)
    early = pitch & ~st.lifted
    both = st.lifted | pitch if ctx.stability_on and True in early.tolist() else None
    for a in (pitch, early, both):
        if a is not None:
            a.setflags(write=False)
    plan = (pitch, early, both)
    _PLAN_MEMO[0] = (ctx, st.lifted, idx, plan)
    return plan


def _pitch(ctx: Context, st: State, w, phi, plan, margin_both, guarded: bool, events: list):
    """Step 10: the lift requests of this tick (`plan` from `_pitch_plan`; margin_both: the CoG margin with
    both modes' lifted axes up, None to compute it here) -> (pitch (n,) bool read-only, the highest k whose
    skipped early lift is reported: the event 'lift_sequence' goes out on the window's first skipping tick
    only, the skip itself is decided on every tick)."""
    reported = st.lift_skip_reported
    if plan is None or guarded:
        return st.lifted, reported
    pitch, early, both = plan
    if both is not None:
        m = margin_both if margin_both is not None else support_margin(ctx.build, w, phi, both)
        if not m > ctx.stability_margin_m:
            k_next = st.k + 1
            if reported < k_next:
                events.append(Event("lift_sequence", f"early lift of axes {[int(i) + 1 for i in np.flatnonzero(early)]} "
                                                     f"before t_{k_next} skipped: CoG margin {m:.4f} m with both "
                                                     f"modes lifted", {"margin": _num(m), "k": k_next}))
                reported = k_next
            pitch = st.lifted & pitch
            pitch.setflags(write=False)
    return pitch, reported


def predict_state(ctx: Context, k_next: int, t: float, w, phi, w_dot, u, trajectory, obstacles, obstacle_vel,
                  obstacle_age: float = 0.0, obstacle_radius=None) -> Prediction:
    """The state at t_{k_next} = k_next dT predicted from the tick at t: w + h w_dot, phi + h phi_dot with
    h = t_{k_next} - t and the current (scaled) w_dot (3,) and u (m,); the obstacles (k, 2) moved at their
    velocity over h plus the age of their sample."""
    t_next = k_next * ctx.dT
    h = max(0.0, t_next - t)
    n = ctx.build.n
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 2)
    obstacle_vel = np.asarray(obstacle_vel, dtype=float).reshape(-1, 2)
    return Prediction(t_next, np.asarray(w, dtype=float) + h * np.asarray(w_dot, dtype=float),
                      np.asarray(phi, dtype=float) + h * np.asarray(u, dtype=float)[:n], trajectory,
                      obstacles + obstacle_vel * (h + obstacle_age), obstacle_vel.copy(),
                      None if obstacle_radius is None else np.asarray(obstacle_radius, dtype=float).reshape(-1))


def _stop(ctx: Context, state: State, reason: str, guard: str, events: list, k: int | None = None,
          switched: bool = False, detail: dict | None = None):
    events.append(Event("stop", f"{guard}: {reason}", {"guard": guard, "reason": reason, **(detail or {})}))
    nxt = at_rest(ctx, state)
    cmd = Command(u=np.zeros(ctx.build.m), lifted=np.zeros(ctx.build.n, dtype=bool), enable=True, stop=reason,
                  guard=guard, k=state.k if k is None else k, t_k=(state.k if k is None else k) * ctx.dT,
                  switched=switched)
    return cmd, nxt, tuple(events)


def joint_limit_detail(ctx: Context, phi: np.ndarray, i: int) -> dict:
    """What names a joint beyond limits.joint_angle: joint i + 1 (1-based, phi_i), its node, value, limit."""
    node = ctx.node_ids[i] if i < len(ctx.node_ids) else i + 1
    return {"joint": i + 1, "node": int(node), "value_rad": round(float(phi[i]), 4),
            "limit_rad": float(ctx.joint_angle_max)}


def _joint_limit_stop(ctx: Context, state: State, phi: np.ndarray, i: int, events: list):
    d = joint_limit_detail(ctx, phi, i)
    reason = (f"joint {d['joint']} (node {d['node']}) at {d['value_rad']:+.3f} rad beyond the limit "
              f"±{d['limit_rad']:g} rad: bring it back with amrctl home or amrctl jog")
    return _stop(ctx, state, reason, "joint_limit", events, detail=d)


def _apply_selection(ctx: Context, state: State, k: int, sel, events: list) -> State:
    """Step 3: the mode for [t_k, t_{k+1}) from the selection result (None: late, keep the current mode)."""
    tab = ctx.table
    if sel is None:
        events.append(Event("selection_late", f"no selection result at t_{k}: keeping {tab.label(state.mode)}",
                            {"k": k}))
        return _in_interval(state, k, state.mode, state.lifted)
    if sel.fallback:
        events.append(Event("selection_fallback", str(sel.reason), {"k": k}))
    idx = int(sel.index)
    if idx == state.mode:
        return _in_interval(state, k, state.mode, state.lifted)
    lifted = tab.lifted[idx]  # a read-only row of the table
    label = tab.label(idx)
    events.append(Event("mode_switch", f"t_{k}: {tab.label(state.mode)} -> {label}",
                        {"k": k, "from": int(state.mode), "to": idx, "label": label, "lifted": lifted.tolist(),
                         "ms": _num(sel.elapsed_ms)}))
    return _in_interval(state, k, idx, lifted)


def _in_interval(st: State, k: int, mode: int, lifted) -> State:
    """`replace(st, k=k, mode=mode, lifted=lifted)` for a read-only `lifted`, without dataclasses.replace's
    field walk and State's copies."""
    return _new_state(mode, lifted, k, st.submitted, st.u_scale, st.u, st.w_dot, st.lift_skip_reported)


def _new_state(mode: int, lifted, k: int, submitted: int, u_scale: float, u, w_dot, lift_skip_reported: int) -> State:
    """A State from arrays that are read-only already (the tick's own): `State(...)` without its copies."""
    st = _NEW(State)
    st.__dict__.update(mode=mode, lifted=lifted, k=k, submitted=submitted, u_scale=u_scale, u=u, w_dot=w_dot,
                       lift_skip_reported=lift_skip_reported)
    return st


def _new_command(u, lifted, pitch, s, V, d_min, kappa, margin, w_dot, w_d, u_scale, k, t_k, switched, request) -> Command:
    """The tick's Command (enable, no stop), fields as `Command(...)` sets them, without the frozen
    dataclass's per-field object.__setattr__."""
    c = _NEW(Command)
    c.__dict__.update(u=u, lifted=lifted, pitch=pitch, enable=True, stop="", guard="", s=s, V=V, d_min=d_min,
                      kappa=kappa, margin=margin, w_dot=w_dot, w_d=w_d, u_scale=u_scale, k=k, t_k=t_k,
                      switched=switched, request=request)
    return c


_NEW = object.__new__


def _measured_stop(ctx: Context, state: State, phi: np.ndarray, w: np.ndarray, events: list):
    """Steps 1-2, the measured state (Python floats: one sum tells finite, one max the joint limit): the stop
    (Command, State, events) when phi (n,) or w (3,) is missing or non-finite or a joint is past its limit,
    else None."""
    n = ctx.build.n
    phl = phi.tolist() if phi.shape == (n,) else None
    if phl is None or not _finite(phl):
        return _stop(ctx, state, "joint feedback missing or non-finite", "feedback", events)
    if w.shape != (3,) or not _finite(w.tolist()):
        return _stop(ctx, state, "head pose missing or non-finite", "nonfinite", events)
    a = list(map(abs, phl))
    i = a.index(max(a))  # the first largest |phi_i|, as np.argmax
    if a[i] > ctx.joint_angle_max:
        return _joint_limit_stop(ctx, state, phi, i, events)
    return None


def _guarded_law(ctx: Context, st: State, t: float, t_k: float, w, phi, w_d, wd_dot, obs, radii, both, events: list):
    """Steps 4-6: the law in the current mode, with the static stability of the measured state in that mode
    from the same kinematics (control_step(..., margin=True); computed only when something is lifted); a
    margin at or below stability_margin_m, or s below singularity_min, grounds every axis and takes the law
    again in mode 0. `both`: the lifted set of a pitch plan whose margin is also wanted (or None).
    -> (State, the law's result, margin [m] (inf when not computed), margin of `both` or None)."""
    b, tab = ctx.build, ctx.table
    check = ctx.stability_on and True in st.lifted.tolist()
    res = control_step(b, ctx.controller, t, t_k, w, phi, tab.rows[st.mode], w_d, wd_dot, obs, margin=check, radii=radii,
                       margin_lifted=both)
    margin_both = None if both is None else getattr(res, "margin_lifted", None)
    margin = math.inf
    if check:
        margin = float(res.margin)
        if not margin > ctx.stability_margin_m:
            events.append(Event("guard", f"stability: CoG margin {margin:.4f} m in {tab.label(st.mode)}: all axes grounded",
                                {"guard": "stability", "margin": _num(margin), "mode": int(st.mode)}))
            st = grounded(ctx, st)
            res = control_step(b, ctx.controller, t, t_k, w, phi, tab.rows[0], w_d, wd_dot, obs, radii=radii)
    if float(res.s) < ctx.singularity_min and st.mode != 0:  # 6: singularity
        events.append(Event("guard", f"singularity: s = {float(res.s):.2e} in {tab.label(st.mode)}: all axes grounded",
                            {"guard": "singularity", "s": _num(res.s)}))
        st = grounded(ctx, st)
        res = control_step(b, ctx.controller, t, t_k, w, phi, tab.rows[0], w_d, wd_dot, obs, radii=radii)
    return st, res, margin, margin_both


def _rate_limited(ctx: Context, state: State, ul: list, u: np.ndarray, w_dot: np.ndarray, events: list):
    """Step 8: one factor for the whole u (n + m,) and w_dot (3,) -> (u, w_dot, scale), read-only arrays."""
    scale = _scale_of(ul, ctx.build.n, ctx.joint_rate_max, ctx.wheel_rate_max)
    if scale < 1.0 and state.u_scale >= 1.0:
        events.append(Event("rate_limit", f"rate limits: whole input scaled by {scale:.3f}", {"u_scale": scale}))
    if scale != 1.0:  # (u * 1.0 is u bit for bit: the law's own fresh arrays are kept on an unlimited tick)
        u = u * scale
        w_dot = w_dot * scale
    u.setflags(write=False)  # fresh arrays: the state and the command share them read-only
    w_dot.setflags(write=False)
    return u, w_dot, scale


def _selection_request(ctx: Context, st: State, t: float, w, phi, w_dot, u, inputs: TickInputs, obs, radii):
    """Step 9: the selection for the next switching time, asked for once, `lead` s before it
    -> (SelectionRequest or None, index of the last switching time asked for)."""
    nxt = st.k + 1
    if st.submitted < nxt and t >= nxt * ctx.dT - ctx.lead - _EPS_T:
        pred = predict_state(ctx, nxt, t, w, phi, w_dot, u, inputs.trajectory, obs, inputs.obstacle_vel,
                             inputs.obstacle_age, radii)
        return SelectionRequest(nxt, pred, st.lifted.copy()), nxt
    return None, st.submitted


def supervise(ctx: Context, state: State, inputs: TickInputs) -> tuple[Command, State, tuple]:
    """One guarded control tick (steps 1-10 of the module docstring) -> (Command, next State, events tuple)."""
    events: list = []
    phi = np.asarray(inputs.phi, dtype=float)
    w = np.asarray(inputs.w, dtype=float)
    stop = _measured_stop(ctx, state, phi, w, events)  # 1-2
    if stop is not None:
        return stop
    # 3: switching time t_k
    t = float(inputs.t)
    k_due = switch_due(ctx, state, t)
    switched = k_due is not None
    st = state if k_due is None else _apply_selection(ctx, state, k_due, inputs.selection, events)
    t_k = st.k * ctx.dT
    # 4-6: the guarded law
    w_d, wd_dot = inputs.trajectory(t)
    obs = np.asarray(inputs.obstacles, dtype=float).reshape(-1, 2)
    radii = inputs.obstacle_radius
    plan = _pitch_plan(ctx, st, t, inputs.next_selection)
    st, res, margin, margin_both = _guarded_law(ctx, st, t, t_k, w, phi, w_d, wd_dot, obs, radii,
                                                None if plan is None else plan[2], events)
    if float(res.s) < ctx.singularity_min:
        return _stop(ctx, st, f"singular configuration: s = {float(res.s):.2e} < {ctx.singularity_min}",
                     "singularity", events, k=st.k, switched=switched)
    # 7: non-finite input
    u = np.asarray(res.u, dtype=float)
    ul = u.tolist()
    if not _finite(ul):
        return _stop(ctx, st, "non-finite control input", "nonfinite", events, k=st.k, switched=switched)
    u, w_dot, scale = _rate_limited(ctx, state, ul, u, np.asarray(res.w_dot, dtype=float), events)  # 8
    request, submitted = _selection_request(ctx, st, t, w, phi, w_dot, u, inputs, obs, radii)  # 9
    guarded = any(e.kind == "guard" for e in events)
    pitch, reported = _pitch(ctx, st, w, phi, plan, margin_both, guarded, events)  # 10
    st = _new_state(st.mode, st.lifted, st.k, submitted, scale, u, w_dot, reported)
    cmd = _new_command(st.u, st.lifted, pitch, float(res.s), float(res.V), float(res.d_min), float(res.kappa), margin,
                       st.w_dot, np.asarray(w_d, dtype=float), scale, st.k, t_k, switched, request)
    return cmd, st, tuple(events)


__all__ = ["Context", "State", "TickInputs", "tick_inputs", "SelectionRequest", "Command", "Event", "initial_state", "grounded",
           "at_rest", "rate_limit_scale", "switch_due", "pitch_window", "predict_state", "supervise"]
