"""The shipped zenoh access control (systemd/zenoh-robot.json5: usrpwd + default-deny ACL), role x
key x action, on loopback against a running daemon.

Each role's session (client mode, as amrctl) tries every action once; the expected matrix is the
one docs/zenoh-security.md documents. `stranger` is in the credentials file but in no subject list
(gets nothing); `anonymous` presents no credentials (no session with the robot at all). The spoof
actions use a second robot name `ghost` (no daemon there), so anything received came from the role.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import can
import pytest

zenoh = pytest.importorskip("zenoh")

from amrd import payloads as pl
from amrd.io.zenoh.config import free_port, make_config
from amrd.runtime.daemon import Daemon
from amrd.io.links import make_daemon
from amrd.testing.lockstep import standin_build as make_build

ROBOT_CONF = Path(__file__).resolve().parents[2] / "systemd" / "zenoh-robot.json5"
USERS = {"amrd": "daemon-secret", "operator": "op-secret", "monitor": "mon-secret", "mocap": "mocap-secret",
         "stranger": "stranger-secret"}
ROLES = {"operator": "operator", "observer": "monitor", "mocap": "mocap", "daemon": "amrd",
         "unlisted": "stranger", "anonymous": None}
ACTIONS = ("put pose", "put obstacles", "query cmd/status", "query cmd/config", "query cmd/stop",
           "query cmd/start", "sub state", "sub event", "sub config", "liveliness get alive",
           "spoof put state", "spoof queryable cmd", "spoof liveliness token")
# role -> the actions it may take (everything else is denied)
ALLOWED = {
    "operator": {"query cmd/status", "query cmd/config", "query cmd/stop", "query cmd/start", "sub state", "sub event",
                 "sub config", "liveliness get alive"},
    "observer": {"query cmd/status", "query cmd/config", "sub state", "sub event", "sub config", "liveliness get alive"},
    "mocap": {"put pose", "put obstacles"},
    # the daemon's own account: publishes, declares its queryable and token (behind a router, or a twin)
    "daemon": {"spoof put state", "spoof queryable cmd", "spoof liveliness token", "liveliness get alive"},
    "unlisted": set(),
    "anonymous": set(),
}
WAIT_S = 0.8  # bounded wait for anything that should arrive (loopback: milliseconds when allowed)


def _session(port, user):
    conf = make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"], user=user,
                       password=USERS[user] if user else None)
    try:
        return zenoh.open(conf)
    except Exception:  # no credentials: the robot refuses the transport
        return None


def _replies(s, key) -> int:
    return len([r for r in s.get(key, timeout=WAIT_S) if r.ok is not None])


def _probe(d, port, op, s, role) -> dict[str, bool]:
    """Every action once for `role`'s session `s` (None: no session); `op`, an operator session of its own
    (never `s`: a session sees its own puts locally), makes events and observes the spoofs."""
    if s is None:
        return {a: False for a in ACTIONS}
    out = {}
    got = {"state": 0, "event": 0, "config": 0}
    subs = [s.declare_subscriber(f"amr/amr1/{k}", (lambda k: lambda smp: got.__setitem__(k, got[k] + 1))(k))
            for k in got]
    c0 = d.net.counters()
    s.put("amr/amr1/pose", pl.pose_payload([0.0, 0.0, 3.14], 1, time.time()))
    s.put("amr/amr1/obstacles", pl.obstacles_payload([[1.0, 1.0]], 1, time.time()))
    time.sleep(0.3)
    c1 = d.net.counters()
    out["put pose"] = c1["pose_ok"] > c0["pose_ok"]
    out["put obstacles"] = c1["obstacles_ok"] > c0["obstacles_ok"]
    for verb in ("status", "config", "stop", "start"):
        out[f"query cmd/{verb}"] = _replies(s, f"amr/amr1/cmd/{verb}") > 0
    out["liveliness get alive"] = len(list(s.liveliness().get("amr/amr1/alive", timeout=WAIT_S))) > 0
    # an event (the operator's command) and a config document while this role's subscribers are declared
    list(op.get("amr/amr1/cmd/stop", timeout=WAIT_S))
    d.net.publish_config(d._config_doc())
    time.sleep(0.4)
    out["sub state"], out["sub event"], out["sub config"] = got["state"] > 0, got["event"] > 0, got["config"] > 0
    for x in subs:
        x.undeclare()
    # spoofs on robot `ghost`, observed by the operator
    seen = []
    osub = op.declare_subscriber("amr/ghost/state", lambda smp: seen.append(1))
    time.sleep(0.2)
    s.put("amr/ghost/state", b'{"v":1,"spoof":true}')
    time.sleep(0.3)
    out["spoof put state"] = bool(seen)
    osub.undeclare()
    q = s.declare_queryable("amr/ghost/cmd/**", lambda query: query.reply(query.key_expr, pl.reply_ok({"spoof": True})))
    time.sleep(0.3)
    out["spoof queryable cmd"] = _replies(op, "amr/ghost/cmd/status") > 0
    q.undeclare()
    tok = s.liveliness().declare_token("amr/ghost/alive")
    time.sleep(0.3)
    out["spoof liveliness token"] = len(list(op.liveliness().get("amr/ghost/alive", timeout=WAIT_S))) > 0
    tok.undeclare()
    return out


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    users = tmp_path_factory.mktemp("acl") / "zenoh-users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    port = free_port()
    conf = make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], config_file=str(ROBOT_CONF),
                       extra={"transport/auth/usrpwd/dictionary_file": str(users),
                              "transport/auth/usrpwd/password": USERS["amrd"]})
    build = make_build()
    bus = can.Bus(interface="virtual", channel=build.can.channel)
    d = make_daemon(build, can_bus=bus, zenoh_config=conf)
    d.open()
    loop = threading.Thread(target=d.run, kwargs={"until": d.clock.now() + 120}, daemon=True)
    loop.start()
    sessions = {}
    try:
        sessions = {role: _session(port, user) for role, user in ROLES.items()}
        sessions["witness"] = op = _session(port, "operator")
        assert op is not None and sessions["operator"] is not None
        time.sleep(0.5)
        yield {role: _probe(d, port, op, sessions[role], role) for role in ROLES}
    finally:
        for s in sessions.values():
            if s is not None:
                s.close()
        d.request_shutdown()
        loop.join(10)
        d.close()
        bus.shutdown()


@pytest.mark.parametrize("role", list(ROLES))
def test_acl_matrix_role(matrix, role):
    got = matrix[role]
    expected = {a: a in ALLOWED[role] for a in ACTIONS}
    wrong = {a: f"expected {'allowed' if expected[a] else 'denied'}, got {'allowed' if got[a] else 'denied'}"
             for a in ACTIONS if got[a] != expected[a]}
    assert not wrong, f"{role}: {wrong}"


def test_acl_observer_cannot_move_the_robot_with_a_fake_pose(matrix):
    assert not matrix["observer"]["put pose"] and not matrix["operator"]["put pose"]


def test_acl_unlisted_user_gets_nothing(matrix):
    assert not any(matrix["unlisted"].values())


def test_acl_shipped_config_is_default_deny():
    import json

    conf = zenoh.Config.from_file(str(ROBOT_CONF))
    assert json.loads(conf.get_json("access_control/enabled")) is True
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
