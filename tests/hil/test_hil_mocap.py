"""The mocap emulator: rate, latency, seeded noise and dropouts, and publication over zenoh on loopback."""
import json
import time

import numpy as np
import pytest

from amrd.build.config import load_build
from amrd import payloads
from amrd.io.zenoh.config import free_port, loopback
from hil.world.mocap import Mocap, MocapParams
from hil.world.plant import ObstacleSpec, Plant

pytestmark = pytest.mark.hil


class Pub:
    def __init__(self):
        self.out = []

    def put(self, data):
        self.out.append(json.loads(data))


def _mocap(params, seed=0):
    plant = Plant(load_build("paper-n8"), obstacles=[ObstacleSpec("o1", (-0.3, -0.1), (0.0, 0.01), 0.03)])
    m = Mocap(plant, params, "amr1", session=None, seed=seed)
    m._pub_pose, m._pub_obs = Pub(), Pub()
    return m


def test_rate_latency_and_payloads():
    m = _mocap(MocapParams(rate_hz=50, latency_s=0.05))
    for i in range(100):  # 1 s at 100 Hz calls
        m.update(i * 0.01)
    poses = m._pub_pose.out
    assert m.sampled == 50 and len(poses) == 48  # 50 Hz; samples after 0.94 s still in flight at 0.99 s
    assert [p["seq"] for p in poses] == list(range(1, 49))
    assert payloads.parse_pose(json.dumps(poses[0]))["w"] == pytest.approx([0.0, 0.0, np.pi])
    obs = payloads.parse_obstacles(json.dumps(m._pub_obs.out[0]))
    assert obs["obstacles"][0]["id"] == "o1" and obs["obstacles"][0]["p"] == pytest.approx([-0.3, -0.1])


def test_noise_and_dropouts_are_seeded():
    p = MocapParams(rate_hz=100, noise_xy_m=0.001, noise_theta_rad=0.01, dropout=0.2)

    def go(seed):
        m = _mocap(p, seed)
        for i in range(200):
            m.update(i * 0.01)
        return [tuple(x["w"]) for x in m._pub_pose.out], m.dropped

    a, b, c = go(1), go(1), go(2)
    assert a == b and a != c
    assert 20 < a[1] < 60
    xs = np.array([w[0] for w in a[0]])
    assert 0.0003 < xs.std() < 0.003


def test_scheduled_dropout_and_delay():
    m = _mocap(MocapParams(rate_hz=100))
    m.schedule_dropout(0.5, 0.8)
    m.schedule_delay(1.0, 1.2, 0.1)
    times = []
    for i in range(150):
        before = m.seq
        m.update(i * 0.01)
        if m.seq != before:
            times.append(i * 0.01)
    gaps = np.diff(times)
    assert gaps.max() == pytest.approx(0.31, abs=0.011)  # dropout 0.5-0.8 s
    assert m.dropped == 30


def test_publishes_over_zenoh_loopback():
    import zenoh

    port = free_port()
    listener = zenoh.open(loopback(port, listen=True))
    got = []
    keys = payloads.keys("amr1")
    sub = listener.declare_subscriber(keys["pose"], lambda s: got.append(payloads.parse_pose(s.payload.to_bytes())))
    talker = zenoh.open(loopback(port, listen=False))
    try:
        plant = Plant(load_build("paper-n8"))
        m = Mocap(plant, MocapParams(rate_hz=100), "amr1", session=talker)
        end = time.monotonic() + 10.0
        i = 0
        while not got and time.monotonic() < end:
            m.update(i * 0.01)
            i += 1
            time.sleep(0.01)
        assert got, "no pose received over zenoh on tcp/127.0.0.1"
        assert got[-1]["w"] == pytest.approx([0.0, 0.0, np.pi])
        assert abs(got[-1]["stamp"] - time.time()) < 5.0
        m.close()
    finally:
        sub.undeclare()
        talker.close()
        listener.close()


def test_initial_sample_is_exact_and_not_counted():
    m = _mocap(MocapParams(rate_hz=100, noise_xy_m=0.01, dropout=1.0))
    m.publish_initial()
    (pose,), (obs,) = m._pub_pose.out, m._pub_obs.out
    assert pose["seq"] == 0 and payloads.parse_pose(json.dumps(pose))["w"] == pytest.approx([0.0, 0.0, np.pi])
    assert obs["seq"] == 0 and payloads.parse_obstacles(json.dumps(obs))["obstacles"][0]["id"] == "o1"
    assert (m.seq, m.obs_seq, m.sampled, m.published) == (0, 0, 0, 0)  # the run's samples start at 1


def test_dropouts_come_in_bursts_of_the_mean_length():
    """dropout = probability that a dropout starts, dropout_frames its mean length (occluded markers):
    the lost samples come in runs whose mean length is near dropout_frames; seeded."""
    runs = {}
    for frames in (1.0, 4.0):
        m = _mocap(MocapParams(rate_hz=100, dropout=0.02, dropout_frames=frames), seed=5)
        lost = []
        for i in range(20000):
            before = m.dropped
            m.sample(i * 0.01)
            lost.append(m.dropped > before)
        lost = np.array(lost)
        starts = np.count_nonzero(lost[1:] & ~lost[:-1]) + lost[0]
        runs[frames] = lost.sum() / starts
    assert runs[1.0] == pytest.approx(1.0, abs=0.1)
    assert runs[4.0] == pytest.approx(4.0, rel=0.2)


def test_latency_jitter_keeps_the_order_and_delays():
    m = _mocap(MocapParams(rate_hz=100, latency_s=0.01, latency_jitter_s=0.005), seed=2)
    for i in range(300):
        m.update(i * 0.01)
    seqs = [p["seq"] for p in m._pub_pose.out]
    stamps = [p["stamp"] for p in m._pub_pose.out]
    assert seqs == sorted(seqs) and stamps == sorted(stamps)
    rel = [r for r, *_ in m._queue]
    assert rel == sorted(rel)
    assert len(seqs) < 300 - 1  # some samples are still held back by latency + jitter


def test_obstacle_radius_is_published():
    m = _mocap(MocapParams(rate_hz=100))
    m.update(0.0)
    obs = payloads.parse_obstacles(json.dumps(m._pub_obs.out[0]))
    assert obs["obstacles"][0]["radius"] == pytest.approx(0.03)
