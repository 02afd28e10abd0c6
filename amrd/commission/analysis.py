"""Measurements + build -> findings, the per-segment table and the `calibration:` section (pure).

Which node drives which joint: Feedback cannot tell (a node reads the encoder of the joint it moves), the head
pose can. With the other joints held and the wheels grounded, turning joint p by dphi turns the head by
-c_p dphi, c_p in [0, 1] falling with p (the part ahead of the joint grows, the part behind shrinks: the head
follows less), and it turns about a point a distance d_p behind the head tip (d_0 = l: the head alone). Nodes
are ordered by c (ties within C_TIE by d; a tie that d cannot break either is reported ambiguous); nodes whose
joint does not reach the head cannot be placed and keep the build's order, reported as unverified when they are
not where the build puts them. A joint reaches the head (`reaches_head`) when c >= C_MIN and the head turned by
more than PLAY_FACTOR x the largest motion of the held joints: those turn within their gear play as the chain
is pushed, and the head turns with that play; a response not well above it is play, not the joint.

The head's sense of rotation also gives the true joint direction (yaw_motor_sign); the Feedback's sense the
product of motor and encoder signs (so yaw_sign = sign(Feedback) x yaw_motor_sign). Without a pose a
negative Feedback is ambiguous (a reversed encoder or a reversed motor need opposite calibrations) and is
reported, not guessed. A wheel's true direction is the head's travel along its heading, with every other
node disabled (their wheels roll freely); with a node missing that is not known, so a wheel that did not move the robot is
reported not tested (with that reason), not as a finding; one that did still gives its direction.
"""
from __future__ import annotations

import math

import firmware_protocol as fp

C_MIN = 0.05  # head rotation / joint excursion below which a joint does not reach the head
PLAY_FACTOR = 2.0  # a head rotation counts only above this many times the held joints' motion (their play)
C_TIE = 0.05  # head responses closer than this are ordered by their pivot distance
D_TIE = 0.25  # ... and pivots closer than this fraction of a link (2 l) cannot order them (ambiguous)
INFO_KINDS = ("not_tested",)  # findings that are not faults of the robot
OFFSET_REPORT_RAD = 0.005  # a zero offset above this is a finding (it is calibrated in any case)


def _sign(x: float) -> int:
    return 1 if x >= 0 else -1


def reaches_head(sm) -> bool:
    """Whether joint sm's head response places it: the head turned by at least C_MIN x the joint's excursion
    AND by more than PLAY_FACTOR x the largest motion of the joints that were held (`others_moved`). A held
    joint turns within its gear play as the chain is pushed (and a rolled wheel through its play): the head
    turns with that play too, so a response not well above it says nothing about the joint under test."""
    if sm.head_dtheta is None or not math.isfinite(sm.yaw_cmd) or sm.yaw_cmd == 0:
        return False
    dtheta = abs(sm.head_dtheta)
    return dtheta >= C_MIN * abs(sm.yaw_cmd) and dtheta > PLAY_FACTOR * abs(sm.others_moved)


def node_order(build, segments: dict) -> tuple[list[int] | None, list[int], list[tuple[int, int]]]:
    """(measured node id per leading segment, nodes that could not be placed (`reaches_head` false), pairs of
    adjacent placed nodes whose order is ambiguous) from the head responses. None when there is no pose.
    Ordered by c = head rotation / joint excursion (falling towards the tail); within C_TIE in c the nearer
    pivot is the joint nearer the head; pivots within D_TIE x 2 l cannot tell: that pair is ambiguous."""
    scored = []
    unplaced = []
    for nid, sm in segments.items():
        if sm.head_dtheta is None or not math.isfinite(sm.yaw_cmd) or sm.yaw_cmd == 0:
            return None, list(segments), []
        if not reaches_head(sm):
            unplaced.append(nid)
            continue
        c = abs(sm.head_dtheta) / abs(sm.yaw_cmd)
        d = abs(sm.head_dlat / sm.head_dtheta)
        scored.append((c, d, nid))
    scored.sort(key=lambda s: -s[0])
    # within a tie in c, the nearer pivot is the joint nearer the head (bubble over adjacent ties)
    for _ in range(len(scored)):
        for j in range(len(scored) - 1):
            a, b = scored[j], scored[j + 1]
            if a[0] - b[0] < C_TIE and b[1] < a[1]:
                scored[j], scored[j + 1] = b, a
    d_tie = D_TIE * 2.0 * build.l
    ambiguous = [(a[2], b[2]) for a, b in zip(scored, scored[1:]) if a[0] - b[0] < C_TIE and b[1] - a[1] < d_tie]
    return [s[2] for s in scored], unplaced, ambiguous


class _Findings:
    """The findings of one analysis, and the texts of those that leave the calibration unverified."""

    def __init__(self):
        self.items: list[dict] = []
        self.unverified: list[str] = []

    def __call__(self, kind, text, segment=None, node=None, value=None, resolved=True) -> None:
        self.items.append({"kind": kind, "segment": segment, "node": node, "value": value, "text": text})
        if not resolved:
            self.unverified.append(text)


def _check_discovery(b, result, find: _Findings) -> None:
    """Aborted run, missing / extra nodes, protocol versions."""
    exp_ids = list(b.node_ids)
    if result.aborted:
        find("aborted", f"commissioning stopped: {result.aborted}", resolved=False)
    disc = result.discovered
    for i, nid in enumerate(exp_ids):
        if nid not in disc:
            find("missing_node", f"segment {i + 1}: node {nid} does not answer (no heartbeat: dead, unpowered or on "
                                 f"another bit rate)", i + 1, nid, resolved=False)
    for nid in sorted(set(disc) - set(exp_ids)):
        find("extra_node", f"node {nid} answers but the build has no segment for it (can.node_ids)", None, nid)
    speaks = fp.protocol(2 if b.can.fd else 1).PROTOCOL_VERSION  # the build's: 2 on CAN FD (can.fd)
    for nid, d in disc.items():
        if d["version"] is not None and d["version"] != speaks:
            find("protocol_version", f"node {nid}: protocol version {d['version']}, this build speaks "
                                     f"{speaks} (update its firmware or can.fd)", None, nid, d["version"], False)


def _node_mapping(b, segs: dict, find: _Findings) -> tuple[list[int], list[int]]:
    """(the node id driving each segment, the nodes not placed by the pose): measured from the head responses
    where they reach the head, the build's order otherwise."""
    n = b.n
    exp_ids = list(b.node_ids)
    mapping = list(exp_ids)
    order, unplaced, ambiguous = node_order(b, segs) if segs else (None, [], [])
    d_tie = D_TIE * 2.0 * b.l
    if order is None:
        if segs:
            find("mapping_unchecked", "node mapping not checked: no pose stream (Feedback cannot tell which joint "
                                      "a node moves)", resolved=False)
        return mapping, list(segs)
    for a, c in ambiguous:  # a pair the pose cannot order: reported; the build's order if it holds the build's slots
        pa, pc = order.index(a), order.index(c)
        if {a, c} == {exp_ids[pa], exp_ids[pc]}:
            order[pa], order[pc] = exp_ids[pa], exp_ids[pc]
        find("mapping_ambiguous", f"segments {pa + 1}/{pc + 1}: nodes {order[pa]} and {order[pc]} turn the head alike "
                                  f"(head responses within {C_TIE:g} and pivots within {d_tie:.3f} m): their order "
                                  f"is not measured, taken as {order[pa]}, {order[pc]} (check by hand)",
             pa + 1, order[pa], [order[pa], order[pc]], resolved=False)
    for pos, nid in enumerate(order):
        mapping[pos] = nid
    rest = [nid for nid in exp_ids if nid not in order]
    tail = list(range(len(order), n))
    if sorted(rest) == sorted(exp_ids[p] for p in tail):
        for p in tail:
            mapping[p] = exp_ids[p]
    else:
        for p, nid in zip(tail, rest):
            mapping[p] = nid
        find("mapping_unresolved", f"segments {tail[0] + 1}..{n}: nodes {rest} do not reach the head pose; their "
                                   f"order is not measured", resolved=False)
    for i, (e, f) in enumerate(zip(exp_ids, mapping)):
        if e != f:
            find("swapped_ids", f"segment {i + 1}: driven by node {f}, the build says node {e}", i + 1, f, f)
    return mapping, unplaced


def _yaw(i: int, nid: int, sm, find: _Findings) -> tuple[int, int, float, float | None]:
    """Segment i's yaw joint -> (encoder sign, motor sign, feedback gain, head response c)."""
    if abs(sm.rest_yaw) > OFFSET_REPORT_RAD:
        find("yaw_offset", f"segment {i + 1}: yaw zero offset {sm.rest_yaw:+.4f} rad", i + 1, nid, sm.rest_yaw)
    k_fb = sm.yaw_fb / sm.yaw_cmd
    c = None if sm.head_dtheta is None else abs(sm.head_dtheta) / abs(sm.yaw_cmd)
    if not 0.5 < abs(k_fb) < 1.5:
        find("yaw_gain", f"segment {i + 1}: node {nid}'s encoder moved {sm.yaw_fb:+.4f} rad for a commanded "
                         f"{sm.yaw_cmd:.4f} rad (blocked joint or wrong encoder scale)", i + 1, nid, k_fb, False)
    mot = _sign(-sm.head_dtheta) if reaches_head(sm) else None
    if mot is None and k_fb < 0:
        why = ("needs the pose stream" if c is None else
               "the head barely turns with it (below the minimum or within the held joints' play), so the pose "
               "cannot tell")
        find("yaw_sign_ambiguous", f"segment {i + 1}: node {nid}'s encoder reads against its command: a reversed "
                                   f"encoder or a reversed motor ({why}; check by hand)",
             i + 1, nid, k_fb, False)
    mot = mot or 1
    enc = _sign(k_fb) * mot
    if enc < 0:
        find("yaw_encoder_sign", f"segment {i + 1}: node {nid}'s yaw encoder is reversed", i + 1, nid, -1)
    if mot < 0:
        find("yaw_motor_sign", f"segment {i + 1}: node {nid}'s yaw servo turns the joint backwards", i + 1, nid, -1)
    if sm.others_moved > 0.25 * abs(sm.yaw_cmd):
        find("other_joint_moved", f"segment {i + 1}: another joint moved {sm.others_moved:.3f} rad while only node "
                                  f"{nid} was enabled", i + 1, nid, sm.others_moved, False)
    return enc, mot, k_fb, c


def _wheels(b, i: int, nid: int, sm, wheel_sign: list[int], find: _Findings, skip_travel: str = "") -> list[dict]:
    """Segment i's wheels: encoder and true direction (sets wheel_sign[k]) -> the table's wheel rows.
    `skip_travel`: why a robot that did not move cannot judge a wheel (a node that does not answer: its own
    wheels are not known to roll freely, they may hold the robot), reported as not tested instead of
    wheel_no_motion; a travel that did happen still gives the wheel's direction."""
    wl = []
    ks = b.wheels_on_axis[i]
    for wm in sm.wheels:
        if wm.slot >= len(ks):
            continue
        k = ks[wm.slot]
        enc_ok = math.isfinite(wm.fb_rad) and wm.fb_rad * wm.cmd_rad > 0
        if not enc_ok:
            find("wheel_encoder", f"segment {i + 1}: node {nid} wheel {wm.slot}: encoder moved {wm.fb_rad:+.3f} rad "
                                  f"for {wm.cmd_rad:+.3f} rad commanded", i + 1, nid, wm.fb_rad, False)
        s = 1
        if wm.head_ds is not None:
            expect = -b.r_w * wm.cmd_rad  # the model's +rho moves the head along -e(theta_h) (hil.world.plant)
            ratio = wm.head_ds / expect
            s = _sign(ratio)
            if abs(ratio) < 0.3 and skip_travel:
                s = 1
                find("not_tested", f"segment {i + 1}: wheel {k + 1} direction not tested: {skip_travel}", i + 1, nid)
            elif abs(ratio) < 0.3:
                find("wheel_no_motion", f"segment {i + 1}: wheel {k + 1} did not move the robot ({wm.head_ds:+.4f} m "
                                        f"for {expect:+.4f} m)", i + 1, nid, ratio, False)
            elif s < 0:
                find("wheel_direction", f"segment {i + 1}: wheel {k + 1} (node {nid} slot {wm.slot}) turns "
                                        f"backwards ({wm.head_ds:+.4f} m for {expect:+.4f} m)", i + 1, nid, ratio)
        wheel_sign[k] = s
        wl.append({"wheel": k + 1, "encoder_rad": round(wm.fb_rad, 4), "travel_m": None if wm.head_ds is None
                   else round(wm.head_ds, 4), "sign": s})
    return wl


def pitch_tolerance_s(rate_hz: float) -> float:
    """How far a measured pitch transition may be from limits.pitch_transition_s before it is a finding: the
    measurement's resolution (it ends at the first Sync whose Feedback shows the new state) and a margin."""
    return max(0.02, 1.5 / rate_hz)


def pitch_time_off(T: float, v: float | None, rate_hz: float) -> bool:
    """A measured transition v [s] that disagrees with the build's T [s]. The measurement ends at the first Sync
    whose Feedback shows the new state, so it reads up to one period long by construction (never short): the
    window is one period wider on the long side."""
    if v is None:
        return False
    tol = pitch_tolerance_s(rate_hz)
    return not (T - tol <= v <= T + 1.0 / rate_hz + tol)


def _tries(samples: list) -> str:
    return "" if len(samples) < 2 else f" (the shortest of {len(samples)} tries: " + \
        ", ".join(f"{x:.3f}" for x in samples) + " s)"


def _pitch(b, i: int, nid: int, sm, find: _Findings) -> None:
    """Segment i's pitch transitions against limits.pitch_transition_s."""
    T = b.pitch_transition_s
    for what, v, tries in (("lift", sm.lift_s, sm.lift_tries), ("ground", sm.ground_s, sm.ground_tries)):
        if v is None and not sm.notes:
            find("pitch_timeout", f"segment {i + 1}: pitch did not {what} within the time limit", i + 1, nid,
                 None, False)
        elif pitch_time_off(T, v, b.rate_hz):
            find("pitch_time", f"segment {i + 1}: pitch {what} takes {v:.3f} s{_tries(tries)}, the build says "
                               f"limits.pitch_transition_s = {T:g} s", i + 1, nid, v)


def analyse(build, result) -> dict:
    """-> {"findings": [...], "table": [...], "calibration": {...}, "clean": bool}."""
    b = build
    n = b.n
    exp_ids = list(b.node_ids)
    find = _Findings()
    _check_discovery(b, result, find)
    disc, segs = result.discovered, result.segments
    mapping, unplaced = _node_mapping(b, segs, find)

    seg_of = {nid: i for i, nid in enumerate(mapping)}
    for nid, d in disc.items():
        i = seg_of.get(nid)
        if i is not None and d["n_wheels"] is not None and d["n_wheels"] != len(b.wheels_on_axis[i]):
            find("wheel_count", f"segment {i + 1}: node {nid} has {d['n_wheels']} wheels, the build "
                                f"{len(b.wheels_on_axis[i])}", i + 1, nid, d["n_wheels"], False)

    missing = [nid for nid in exp_ids if nid not in disc]
    skip_travel = (f"node{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))} "
                   f"{'do' if len(missing) > 1 else 'does'} not answer and may hold the robot (its wheels are "
                   f"not known to roll freely)") if missing else ""
    yaw_sign, yaw_motor, yaw_off = [1] * n, [1] * n, [0.0] * n
    wheel_sign = [1] * b.n_w
    lift_s, ground_s = [None] * n, [None] * n
    T = b.pitch_transition_s
    table = []
    for i in range(n):
        nid = mapping[i]
        sm = segs.get(nid)
        row = {"segment": i + 1, "node_expected": exp_ids[i], "node_found": nid if sm is not None else None,
               "wheels_expected": len(b.wheels_on_axis[i]), "wheels_found": (disc.get(nid) or {}).get("n_wheels"),
               "version": (disc.get(nid) or {}).get("version")}
        if sm is None:
            table.append(row)
            continue
        yaw_off[i] = round(sm.rest_yaw, 4)
        enc, mot, k_fb, c = _yaw(i, nid, sm, find)
        yaw_sign[i], yaw_motor[i] = enc, mot
        wl = _wheels(b, i, nid, sm, wheel_sign, find, skip_travel)
        lift_s[i], ground_s[i] = sm.lift_s, sm.ground_s
        _pitch(b, i, nid, sm, find)
        for note in sm.notes:
            find("not_tested", f"segment {i + 1}: {note}", i + 1, nid)
        row.update({"yaw_offset_rad": round(sm.rest_yaw, 4), "yaw_feedback_gain": round(k_fb, 3),
                    "head_response": None if c is None else round(float(c), 3),
                    "placed_by_pose": nid not in unplaced, "yaw_sign": enc, "yaw_motor_sign": mot,
                    "wheels": wl, "lift_s": sm.lift_s, "ground_s": sm.ground_s, "pitch_expected_s": T})
        table.append(row)

    cal = {"verified": not find.unverified, "source": f"amrctl commission of build {b.name}",
           "node_ids": mapping, "yaw_sign": yaw_sign, "yaw_offset_rad": yaw_off, "yaw_motor_sign": yaw_motor,
           "wheel_sign": wheel_sign,
           "pitch_lift_s": [round(x, 3) if x is not None else T for x in lift_s],
           "pitch_ground_s": [round(x, 3) if x is not None else T for x in ground_s],
           "unverified": find.unverified}
    faults = [f for f in find.items if f["kind"] not in INFO_KINDS]
    return {"findings": find.items, "table": table, "calibration": cal, "clean": not faults}
