"""Reading the daemon's telemetry (amr/R/state) tolerantly: one normal form for monitor and plot.

The authoritative payload description is docs/zenoh-api.md. This reader accepts the documented
fields and a few spellings of them, and never raises on a missing or odd field (it yields None):

  t | stamp            time [s]                  state            daemon state (IDLE, RUNNING, ...)
  w, w_d               head pose / desired [3]   phi              joint angles [n]
  u                    commanded [phi_dot..., rho_dot...]  (u_phi_dot, u_rho_dot here)
  phi_dot, rho_dot     measured rates (CAN feedback); without them, the commanded ones
  mode | sigma         mode index (int)          lifted           [n] bools, or 1-based lifted axes
  sigma (object)       {"mode"|"index", "lifted"}
  s, V, d_min          indicators                faults           list of names, or {name: bool}
  tick | timing        loop timing statistics    obstacles        [[x, y]] or [{"p": [x, y]}]
  mode_label, stop_reason, pose_age_s               shown as is
Numbers sent as null (the daemon's NaN/inf) read as NaN inside vectors and None as scalars.
"""
from __future__ import annotations

import math


def _num(x):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x)


def _vec(x, n=None):
    """A list of numbers (null entries, as the daemon sends NaN, become NaN), or None."""
    if not isinstance(x, list) or (n is not None and len(x) != n):
        return None
    out = [math.nan if v is None else _num(v) for v in x]
    return None if any(v is None for v in out) else out


def _lifted(x, n):
    """-> list of n bools, or None."""
    if not isinstance(x, list):
        return None
    if all(isinstance(v, bool) for v in x):
        return list(x) if n is None or len(x) == n else None
    if n is not None and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= n for v in x):
        return [i + 1 in x for i in range(n)]
    return None


def _faults(x) -> list[str]:
    if isinstance(x, dict):
        return sorted(str(k) for k, v in x.items() if v)
    if isinstance(x, list):
        return [str(v) for v in x]
    if isinstance(x, str) and x:
        return [x]
    return []


def _obstacles(x):
    if not isinstance(x, list):
        return None
    out = []
    for o in x:
        p = o.get("p") if isinstance(o, dict) else o
        p = _vec(p, 2)
        if p is not None:
            out.append(p)
    return out


def normalize(doc: dict) -> dict:
    """A telemetry document -> {t, state, mode, mode_label, lifted, w, w_d, phi, phi_dot, rho_dot,
    u_phi_dot, u_rho_dot, s, V, d_min, faults, stop_reason, pose_age_s, tick, obstacles};
    absent or unreadable fields are None (faults: [], tick: {})."""
    phi = _vec(doc.get("phi"))
    n = len(phi) if phi is not None else None
    sigma = doc.get("sigma")
    mode = doc.get("mode")
    lifted = doc.get("lifted")
    if isinstance(sigma, dict):
        mode = sigma.get("mode", sigma.get("index", mode))
        lifted = sigma.get("lifted", lifted)
    elif mode is None:
        mode = sigma
    mode = int(mode) if isinstance(mode, int) and not isinstance(mode, bool) else None
    if n is None and isinstance(lifted, list) and all(isinstance(v, bool) for v in lifted):
        n = len(lifted)
    phi_dot, rho_dot = _vec(doc.get("phi_dot"), n), _vec(doc.get("rho_dot"))
    u = _vec(doc.get("u"))
    u_phi_dot = u_rho_dot = None
    if u is not None and n is not None and len(u) >= n:
        u_phi_dot, u_rho_dot = u[:n], u[n:]
    t = _num(doc.get("t"))
    if t is None:
        t = _num(doc.get("stamp"))
    tick = doc.get("tick", doc.get("timing"))
    state = doc.get("state")
    label, why = doc.get("mode_label"), doc.get("stop_reason")
    return {
        "t": t,
        "state": str(state) if state is not None else None,
        "mode": mode,
        "lifted": _lifted(lifted, n),
        "w": _vec(doc.get("w"), 3),
        "w_d": _vec(doc.get("w_d"), 3),
        "phi": phi,
        "phi_dot": phi_dot if phi_dot is not None else u_phi_dot,
        "rho_dot": rho_dot if rho_dot is not None else u_rho_dot,
        "u_phi_dot": u_phi_dot,
        "u_rho_dot": u_rho_dot,
        "mode_label": str(label) if isinstance(label, (str, int)) else None,
        "stop_reason": str(why) if isinstance(why, str) and why else None,
        "pose_age_s": _num(doc.get("pose_age_s")),
        "s": _num(doc.get("s")),
        "V": _num(doc.get("V")),
        "d_min": _num(doc.get("d_min")),
        "faults": _faults(doc.get("faults")),
        "tick": tick if isinstance(tick, dict) else {},
        "obstacles": _obstacles(doc.get("obstacles")),
    }


def head_error(w, w_d) -> float | None:
    """Position error |w[:2] - w_d[:2]| [m]."""
    if w is None or w_d is None:
        return None
    e = math.hypot(w[0] - w_d[0], w[1] - w_d[1])
    return e if math.isfinite(e) else None
