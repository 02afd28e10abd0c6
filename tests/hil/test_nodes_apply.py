"""The nodes' motors written into the plant's command arrays (`VirtualNodes.apply`) against the plant's own setters
node by node (what apply called before): the same arrays bit for bit, signs of zero included, for random set-points,
states and dead nodes, one bus and each of two."""
import math

import can
import firmware_protocol as fp
import numpy as np
import pytest

from amrd.build.config import load_build
from firmware_protocol.node import PendingSetpoint
from hil.world.nodes import VirtualNodes
from hil.world.plant import Plant

pytestmark = pytest.mark.hil

TWO_BUSES = [{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [5, 6, 7, 8]}]


def by_setters(nodes, plant, channel):
    """What apply wrote before: each node's values through Plant.set_yaw_rate / set_lift / set_wheel_free /
    set_wheel_rate."""
    b = nodes.build
    where = {k: bus["channel"] for bus in (b.can.buses or ()) for k in bus["nodes"]}
    for i, node in enumerate(nodes.nodes):
        if channel is not None and where[b.node_ids[i]] != channel:
            continue
        dead = i in nodes.silent
        a = None if dead else node.setpoint
        yaw, lift, wr = (0.0, False, (0.0, 0.0)) if a is None else (a.yaw_rate, a.lift, a.wheel_rate)
        plant.set_yaw_rate(i, nodes.yaw_dir[i] * yaw)
        plant.set_lift(i, lift)
        free = not dead and node.state is fp.NodeState.PRE_OPERATIONAL
        for slot, k in enumerate(nodes.slots[i]):
            plant.set_wheel_free(k, free)
            plant.set_wheel_rate(k, nodes.wheel_dir[i] * wr[slot])


def arrays(p: Plant) -> list[bytes]:
    return [p.yaw_cmd.tobytes(), p.wheel_cmd.tobytes(), p.wheel_free.tobytes(), p.lift_req.tobytes()]


@pytest.mark.parametrize("buses", [None, TWO_BUSES])
def test_apply_writes_what_the_setters_write(monkeypatch, buses):
    b = load_build("paper-n8")
    if buses:
        b = b.with_changes(can={"fd": True, "buses": buses})
    rng = np.random.default_rng(3)
    values = [0.0, -0.0, 0.3, -1.5, 1e9, math.nan]  # zeros of both signs, a rate beyond the wheels' limit, a NaN
    table = {}
    monkeypatch.setattr(fp.NodeStateMachine, "setpoint", property(lambda self: table[self.node_id][0]))
    monkeypatch.setattr(fp.NodeStateMachine, "state", property(lambda self: table[self.node_id][1]))
    twins = [Plant(b), Plant(b)]
    bus = can.Bus(interface="virtual", channel="test-nodes-apply")
    try:
        nodes = [VirtualNodes(b, p, bus) for p in twins]
        for _ in range(60):
            for nid in b.node_ids:  # a set-point (or none: stopped) and a state per node
                sp = PendingSetpoint(float(rng.choice(values)), (float(rng.choice(values)),
                                        float(rng.choice(values))), bool(rng.random() < 0.3), True, 0)
                table[nid] = (sp if rng.random() < 0.8 else None,
                              fp.NodeState.PRE_OPERATIONAL if rng.random() < 0.3 else fp.NodeState.OPERATIONAL)
            for n in nodes:
                n.silent = {int(rng.integers(b.n))} if rng.random() < 0.2 else set()
            nodes[1].silent = nodes[0].silent
            channel = None if not buses else ("can0", "can1")[int(rng.integers(2))]
            nodes[0].apply(channel)
            by_setters(nodes[1], twins[1], channel)
            assert arrays(twins[0]) == arrays(twins[1])
            assert twins[0]._pitch_idle == twins[1]._pitch_idle  # a changed lift request woke the pitch servos alike
    finally:
        bus.shutdown()
