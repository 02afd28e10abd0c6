"""The plant's compiled passes over chipmunk (hil.world.body_kernel through hil.world.body_io: the links' poses, the
wheel constraints' re-anchoring, the yaw servos' and the wheel motors' substeps, the joints' angles and rates)
against the cffi calls they replace: two plants driven alike, one with and one without them, in the same state bit
for bit after every step."""
import numpy as np
import pytest

from amrd.build.config import load_build

pytestmark = pytest.mark.hil

pytest.importorskip("pymunk")

from hil.world import chipmunk as cm  # noqa: E402
from hil.world import kernels  # noqa: E402
from hil.world.plant import Plant  # noqa: E402
from hil.world.plant_params import PlantParams  # noqa: E402


def state(p: Plant) -> bytes:
    """Every body's pose and velocities, the wheel grounds' too, the motors' rates, forces and impulses: as bits."""
    bodies = p._bodies + [wh.ground for wh in p.wheels if wh.ground is not None]
    v = [cm.pose(b) + tuple(b.velocity) + (b.angular_velocity,) for b in bodies]
    m = [(mo.rate, mo.max_force, mo.impulse) for mo in p.motors]
    g = [tuple(wh.joint.groove_a) + tuple(wh.joint.groove_b) + (wh.joint.max_force,)
         for wh in p.wheels if wh.active is None]
    w = [p.wheel_rate, p.wheel_angle, p.wheel_engaged.astype(float), p.wheel_loop.gap]
    return np.array([x for row in v + m + g + w for x in row], dtype=float).tobytes()


def test_the_compiled_passes_move_the_plant_as_the_cffi_calls_do():
    if kernels.bodies() is None:
        pytest.skip("the compiled passes are not loaded here (numpy path, or another ABI)")
    b = load_build("paper-n8")
    twins = [Plant(b, PlantParams()), Plant(b, PlantParams())]
    twins[1].wheel_room.io = None  # the cffi calls
    io = twins[0].wheel_room.io
    assert io is not None
    calls = {"poses": 0, "reanchor": 0, "yaw_servo": 0, "joint_differences": 0, "wheel_step": 0}
    for name in calls:  # count the compiled passes the plant takes
        def counted(*a, _f=getattr(io, name), _n=name, **kw):
            calls[_n] += 1
            return _f(*a, **kw)
        setattr(io, name, counted)
    rng = np.random.default_rng(7)
    for k in range(160):
        if k % 20 == 0:  # new commands: yaw rates, wheel rates, a wheel whose servo is off, one axis lifted
            yaw, wheel = rng.normal(0.0, 0.4, b.n), rng.normal(0.0, 3.0, b.n_w)
            free, lift = int(rng.integers(b.n_w)), int(rng.integers(-1, b.n))
        for p in twins:
            for i in range(b.n):
                p.set_yaw_rate(i, yaw[i])
                p.set_lift(i, i == lift)
            for j in range(b.n_w):
                p.set_wheel_rate(j, wheel[j])
                p.set_wheel_free(j, j == free)
            p.step(1e-3)
        assert state(twins[0]) == state(twins[1]), f"step {k}"
        assert [x.tobytes() for x in (twins[0].phi(), twins[0].w())] == [x.tobytes() for x in (twins[1].phi(),
                                                                                                twins[1].w())]
        assert repr(twins[0].joint_encoders()) == repr(twins[1].joint_encoders())  # bit for bit
    assert min(calls.values()) >= 150, calls  # every pass compiled at (nearly) every step
    assert not twins[0].wheel_engaged.all()  # some wheel inside its play: rolled by the chain (its rolling rate read)


def test_the_compiled_encoders_round_half_to_even_as_pythons_round_does():
    if kernels.bodies() is None:
        pytest.skip("the compiled passes are not loaded here (numpy path, or another ABI)")
    import math
    import types

    from hil.world.actuators import Encoders

    p = Plant(load_build("paper-n8"), PlantParams())
    io = p.wheel_room.io
    halves = [0.0, 1.25, 2.0, 3.25, -0.25, -1.5, 0.75, 0.65, 1.65]  # joints 1.25, 0.75, ...: k + 1/2 q; -0.1: 0, not -0
    for b, a in zip(p._bodies, halves):
        b.angle, b.angular_velocity = a, 0.25 * a
    for lat in (0.0, 0.5):
        enc = types.SimpleNamespace(latency=lat, q=0.5)
        ref = [Encoders.read(enc, b - a, w - v) for (a, v), (b, w) in zip(
            [(x, 0.25 * x) for x in halves], [(x, 0.25 * x) for x in halves[1:]])]
        assert repr(io.joint_encoders(enc)) == repr(ref)
    p._bodies[3].angular_velocity = math.nan  # not finite: the compiled pass declines, Python's round refuses it
    assert io.joint_encoders(types.SimpleNamespace(latency=0.5, q=0.5)) is None
