"""Building zenoh configurations: the robot's from its build file, and loopback ones for tests and the HIL.

Rules for every test, benchmark and the HIL demo: multicast and gossip scouting disabled, explicit
tcp/127.0.0.1 endpoints (docs/design.md §Conventions).
"""
from __future__ import annotations

import json



def make_config(mode: str = "peer", connect=(), listen=(), multicast_scouting: bool = False,
                config_file: str | None = None, user: str | None = None, password: str | None = None,
                extra: dict | None = None):
    """A zenoh.Config. `config_file` (JSON5) is loaded first; explicit arguments override it.

    user/password: zenoh's usrpwd authentication for this session (transport/auth/usrpwd).
    extra: {json5 path: python value} inserted last (e.g. {"access_control": {...}}).
    """
    import zenoh

    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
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
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    for k, v in (extra or {}).items():
        conf.insert_json5(k, json.dumps(v))
    return conf


def from_build_section(z: dict, **overrides):
    """The daemon's config from the build file's `zenoh` section (keys: mode, connect, listen,
    multicast_scouting, config_file), with keyword overrides."""
    args = dict(mode=z["mode"], connect=z["connect"], listen=z["listen"],
                multicast_scouting=z["multicast_scouting"], config_file=z["config_file"])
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


