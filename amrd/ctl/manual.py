"""`amrctl home` and `amrctl jog`: the way back inside the joint limits without an edit or a power cycle.

    amrctl home [--rate R]                      every joint to phi = 0 at a reduced rate (cmd/home)
    amrctl jog JOINT RATE [--duration S]        joint JOINT (1-based) at RATE rad/s for S s (cmd/jog)

The daemon accepts them in IDLE or STOPPED (after a joint-limit stop: `reset`, then `home`), with every
node answering and no fault; it runs them in its MANUAL state under the guards of amrd.control.manual
and returns to IDLE when done (`stop` ends them early). Rates above the daemon's reduced rate are refused.
"""
from __future__ import annotations

from amrd.ctl.argtypes import finite, joint, positive

MANUAL_VERBS = ("home", "jog")


def add_parsers(sub) -> None:
    h = sub.add_parser("home", help="drive every joint back to 0 at a reduced rate (IDLE or STOPPED; then IDLE)",
                       epilog="example: amrctl reset && amrctl home   (after a joint-limit stop)")
    h.add_argument("--rate", type=positive, metavar="R",
                   help="joint rate [rad/s] (default and maximum: the daemon's reduced rate)")
    j = sub.add_parser("jog", help="turn one joint at a small rate for a bounded time (IDLE or STOPPED; then IDLE)",
                       epilog="example: amrctl jog 3 -0.05 --duration 2   (joint 3 toward negative phi for 2 s)")
    j.add_argument("joint", type=joint, metavar="JOINT", help="joint number, 1-based (phi_1 is the head's joint)")
    j.add_argument("rate", type=finite, metavar="RATE", help="signed joint rate [rad/s]")
    j.add_argument("--duration", type=positive, default=1.0, metavar="S", help="seconds (default 1, at most 5)")


def request(a) -> tuple[str, dict]:
    """The command verb and body of `home` / `jog`."""
    if a.verb == "home":
        return "home", ({} if a.rate is None else {"rate": a.rate})
    return "jog", {"joint": a.joint, "rate": a.rate, "duration": a.duration}


__all__ = ["MANUAL_VERBS", "add_parsers", "request"]
