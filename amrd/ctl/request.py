"""What an amrctl invocation asks of the daemon, checked before any connection: the command verb and its
body (a trajectory from a CSV file validated as the daemon validates it), and the zenoh target
(endpoints, the usrpwd password). A bad argument is a CtlError with exit 2 (usage), one line."""
from __future__ import annotations

import json
import os

from amrd.build.endpoints import endpoint_problem
from amrd.ctl.link import EXIT_OK, EXIT_USAGE, CtlError, Target
from amrd.ctl.manual import MANUAL_VERBS, request as manual_request
from amrd.ctl.parser import PASSWORD_ENV
from amrd.ctl.status import print_result

__all__ = ["command_request", "target", "send_file_trajectory"]


def _password(a) -> str | None:
    """The usrpwd password: --password-file, then --password, then $AMRCTL_PASSWORD; required with --user."""
    sources = [x for x in ("password_file", "password") if getattr(a, x)]
    if len(sources) > 1:
        raise CtlError("give the password once: --password-file or --password", EXIT_USAGE)
    pw = None
    if a.password_file:
        try:
            with open(a.password_file, encoding="utf-8") as f:
                pw = f.readline().rstrip("\r\n")
        except (OSError, UnicodeDecodeError) as e:
            why = e.strerror if isinstance(e, OSError) else "not UTF-8 text"
            raise CtlError(f"--password-file {a.password_file}: cannot read it ({why})", EXIT_USAGE) from None
        if not pw:
            raise CtlError(f"--password-file {a.password_file}: the first line is empty", EXIT_USAGE)
    elif a.password is not None:
        pw = a.password
    elif a.user is not None:
        pw = os.environ.get(PASSWORD_ENV) or None
    if a.user is None and pw is not None:
        raise CtlError("a password without --user: give --user NAME too", EXIT_USAGE)
    if a.user is not None and not pw:
        raise CtlError(f"--user {a.user} needs a password: --password-file FILE, ${PASSWORD_ENV} or --password",
                       EXIT_USAGE)
    return pw


def target(a) -> Target:
    for flag, eps in (("-e/--connect", a.connect), ("-l/--listen", a.listen)):
        for ep in eps:
            p = endpoint_problem(ep)
            if p:
                raise CtlError(f"{flag}: {p}", EXIT_USAGE)
    return Target(robot=a.robot, connect=tuple(a.connect), listen=tuple(a.listen), mode=a.mode, config_file=a.config,
                  multicast_scouting=not a.no_multicast_scouting, timeout=a.timeout, user=a.user,
                  password=_password(a))


def command_request(a) -> tuple[str, dict | None]:
    """The command verb and body of a command invocation."""
    if a.verb in MANUAL_VERBS:
        return manual_request(a)
    if a.verb == "trajectory":
        if (a.kind is None) == (a.file is None):
            raise CtlError("trajectory: give a KIND (line, arc, hold, paper) or --file PATH, not both"
                           if a.kind else "trajectory: give a KIND (line, arc, hold, paper) or --file PATH", EXIT_USAGE)
        if a.file is not None:
            return "trajectory", _file_trajectory(a, _build_speed_max(a.build) if a.build else None)
        if a.path_speed is not None or a.build is not None:
            raise CtlError(f"trajectory {a.kind}: --path-speed and --build go with --file", EXIT_USAGE)
        body = {"type": a.kind}
        if a.kind in ("line", "arc"):
            body["speed"] = a.speed
        if a.kind == "arc":
            body["radius"] = a.radius
        return "trajectory", body
    if a.verb == "call":
        if not a.body.strip():
            return a.cmd, None
        try:
            body = json.loads(a.body)
        except json.JSONDecodeError as e:
            raise CtlError(f"call: body is not JSON: {e}", EXIT_USAGE) from None
        if not isinstance(body, dict):
            raise CtlError("call: body must be a JSON object", EXIT_USAGE)
        return a.cmd, body
    if a.verb == "start" and a.force:
        return "start", {"force": True}
    return a.verb, None


def _file_trajectory(a, speed_max: float | None) -> dict:
    """The trajectory document of `--file`, validated as the daemon validates it (speed within speed_max when
    known); a bad file is a usage error, one line naming the file and its line."""
    from amrd.build.schema import ConfigError
    from amrd.trajectory_file import load_trajectory_csv

    try:
        return load_trajectory_csv(a.file, speed=a.path_speed, frame=a.path_frame, speed_max=speed_max)
    except ConfigError as e:
        raise CtlError(str(e).splitlines()[0], EXIT_USAGE) from None


def _build_speed_max(spec) -> float:
    """limits.wheel_rate * r_w of a build: a shipped name or file (str), or the daemon's config document (dict)."""
    from amrd.build.config import load_build, parse_build
    from amrd.build.schema import ConfigError

    try:
        b = parse_build(spec, "the daemon's config") if isinstance(spec, dict) else load_build(spec)
    except ConfigError as e:
        raise CtlError(f"--build: {str(e).splitlines()[0]}", EXIT_USAGE) from None
    return b.wheel_rate_max * b.r_w


def send_file_trajectory(a, link, body: dict, out) -> int:
    """Check the file's speeds against the daemon's own build (unless --build gave one), then send it."""
    if a.build is None:
        try:
            speed_max = _build_speed_max(link.command("config"))
        except CtlError as e:
            if e.code != EXIT_USAGE:
                raise
            speed_max = None  # a config this amrctl cannot read: the daemon checks the speeds itself
        if speed_max is not None:
            body = _file_trajectory(a, speed_max)
    print_result(link.command("trajectory", body), out)
    return EXIT_OK

