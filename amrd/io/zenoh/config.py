"""Building zenoh configurations: the robot's from its build file, and loopback ones for tests and the HIL.

Rules for every test, benchmark and the HIL demo: multicast and gossip scouting disabled, explicit
tcp/127.0.0.1 endpoints (docs/design.md §Conventions).

Errors reach the user as one line naming what to change, never zenoh's Rust message with its build
paths: endpoints are checked here before zenoh parses them, the config file is checked for
existence and its parse error reduced to line/column and reason (`ZenohConfigError`), and
`open_session` turns zenoh's open failures (port in use, no such address, nothing listening) into
`ZenohOpenError`.
"""
from __future__ import annotations

import json
import os
import re

from amrd.build.endpoints import EndpointError, check_endpoints


class ZenohConfigError(ValueError):
    """The zenoh configuration cannot be built: a malformed endpoint or config file (one line)."""


class ZenohOpenError(RuntimeError):
    """zenoh.open failed; the message says which endpoint and what to change (one line)."""


_RUST_AT = re.compile(r"\s*\bat /\S+?\.rs:\d+\.?")


def zenoh_error_text(e) -> str:
    """zenoh's error message without Rust source paths, Json5Err wrappers or parser art: one line."""
    s = str(e)
    m = re.search(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+)', s, re.S)
    if m:
        s = m.group(1)
    s = _RUST_AT.sub("", s)
    m = re.search(r"-->\s*(\d+):(\d+).*?=\s*(.+)$", s, re.S)  # the JSON5 parser's caret picture
    if m:
        s = f"line {m.group(1)} column {m.group(2)}: {m.group(3).strip()}"
    s = " ".join(s.split()).strip(" .[]")
    return s or type(e).__name__


def load_config_file(path: str):
    import zenoh

    if not os.path.exists(path):
        raise ZenohConfigError(f"zenoh config file {path}: no such file (give an existing JSON5 file)")
    if not os.path.isfile(path):
        raise ZenohConfigError(f"zenoh config file {path}: not a file")
    try:
        with open(path, "rb"):
            pass
    except OSError as e:
        raise ZenohConfigError(f"zenoh config file {path}: cannot read it ({e.strerror})") from None
    try:
        return zenoh.Config.from_file(path)
    except Exception as e:
        raise ZenohConfigError(f"zenoh config file {path}: not a valid zenoh JSON5 configuration: "
                               f"{zenoh_error_text(e)}") from None


def _insert(conf, key: str, value) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as e:
        raise ZenohConfigError(f"zenoh config {key}: {zenoh_error_text(e)}") from None


def open_session(conf, connect=(), listen=()):
    """zenoh.open(conf), its failure as one ZenohOpenError line naming the endpoint to fix."""
    import zenoh

    try:
        return zenoh.open(conf)
    except Exception as e:
        raise ZenohOpenError(describe_open_error(e, connect, listen)) from None


def describe_open_error(e, connect=(), listen=()) -> str:
    s = str(e)
    m = re.search(r"bound to (\S+?):? \[", s)
    ep = m.group(1) if m else (", ".join(listen) or "the listen endpoint")
    if "Address already in use" in s:
        return f"cannot listen on {ep}: the port is in use (another amrd, zenohd or program): choose another port or stop it"
    if "Cannot assign requested address" in s:
        return f"cannot listen on {ep}: not an address of this machine: listen on one of its own addresses"
    if "Permission denied" in s and m:
        return f"cannot listen on {ep}: permission denied (ports below 1024 need privileges): choose a port >= 1024"
    if "lookup address" in s:
        return f"cannot resolve a host name in {', '.join(tuple(listen) + tuple(connect))}: use an IP address or a known name"
    if "Unable to connect" in s:
        return f"cannot connect to {', '.join(connect) or 'the connect endpoint'}: nothing is listening there"
    return f"zenoh: {zenoh_error_text(e)}"



def make_config(mode: str = "peer", connect=(), listen=(), multicast_scouting: bool = False,
                config_file: str | None = None, user: str | None = None, password: str | None = None,
                extra: dict | None = None, reconnect_max_s: float | None = None):
    """A zenoh.Config. `config_file` (JSON5) is loaded first; explicit arguments override it.

    reconnect_max_s: the longest wait between two attempts to (re)open a `connect` endpoint
    (connect/retry: first retry after min(0.1 s, this), doubling up to this); None keeps zenoh's.
    user/password: zenoh's usrpwd authentication for this session (transport/auth/usrpwd).
    extra: {json5 path: python value} inserted last (e.g. {"access_control": {...}}).
    Raises ZenohConfigError (one line) on a malformed endpoint or config file.
    """
    import zenoh

    try:
        connect = check_endpoints(connect, "zenoh connect")
        listen = check_endpoints(listen, "zenoh listen")
    except EndpointError as e:
        raise ZenohConfigError(str(e)) from None
    conf = load_config_file(config_file) if config_file else zenoh.Config()
    _insert(conf, "mode", mode)
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    if not multicast_scouting:
        conf.insert_json5("scouting/gossip/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    elif isinstance(json.loads(conf.get_json("listen/endpoints")), dict):
        # zenoh's per-mode default makes a peer listen on tcp/[::]:0 (every interface): a session
        # listens only where it is told (explicit endpoints here, or a list in config_file)
        conf.insert_json5("listen/endpoints", "[]")
    if reconnect_max_s is not None:
        hi = max(1, int(round(float(reconnect_max_s) * 1000)))
        _insert(conf, "connect/retry", {"period_init_ms": min(100, hi), "period_max_ms": hi,
                                        "period_increase_factor": 2.0})
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    for k, v in (extra or {}).items():
        _insert(conf, k, v)
    return conf


def from_build_section(z: dict, **overrides):
    """The daemon's config from the build file's `zenoh` section (keys: mode, connect, listen,
    multicast_scouting, config_file, reconnect_max_s), with keyword overrides."""
    args = dict(mode=z["mode"], connect=z["connect"], listen=z["listen"],
                multicast_scouting=z["multicast_scouting"], config_file=z["config_file"],
                reconnect_max_s=z.get("reconnect_max_s"))
    args.update(overrides)
    return make_config(**args)


def loopback(port: int, listen: bool, mode: str = "peer", **kw):
    """A loopback-only config: listen on (or connect to) tcp/127.0.0.1:port, no scouting."""
    ep = [f"tcp/127.0.0.1:{port}"]
    return make_config(mode=mode, listen=ep if listen else (), connect=() if listen else ep, **kw)


def free_port() -> int:
    """A currently free TCP port on 127.0.0.1 (for tests)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


