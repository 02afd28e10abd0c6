"""The plant's physical parameters: friction, the support model, and the actuators, with two presets.

`xm430` (the default): the actuators of a robot built from catalogue parts, figures from their datasheets
where the datasheet gives them (docs/hil.md §Plant physics lists each figure and its source):
  yaw and pitch servos  ROBOTIS Dynamixel XM430-W350 (12 V): stall torque 4.1 N·m, no-load speed 46 rpm
                        (4.8 rad/s), 12-bit contactless absolute encoder on the output (4096 counts/rev)
  wheel motors          Pololu 75:1 Micro Metal Gearmotor HPCB 12 V with 12 CPR encoder: no-load 450 rpm,
                        stall 1.0 kg·cm (0.098 N·m), 12 x 75.81 = 909 counts/rev at the wheel
The loop bandwidths, the backlash, the accelerations and the feedback latency are not datasheet figures:
they are assumed values for such a servo and its node (docs/hil.md says which).

`ideal`: the plant before actuator physics — ideal rate servos, grip fading linearly during a lift,
loads by the lever rule along the chain, and a robot that cannot tip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from amrd.build.schema import F, M

XM430_STALL_NM = 4.1  # XM430-W350 stall torque at 12 V [N·m]
XM430_NO_LOAD_RAD_S = 46.0 * 2.0 * math.pi / 60.0  # 46 rpm at 12 V
XM430_COUNTS = 4096  # 12-bit absolute encoder, one turn
WHEEL_COUNTS = 909  # 12 CPR on the motor shaft x 75.81:1


@dataclass(frozen=True)
class LoopParams:
    """A velocity-loop actuator: the output rate follows the command as a first-order loop of bandwidth
    `bandwidth_hz` (inf: at once), its change limited to `accel_max` [rad/s^2], its magnitude to `rate_max`;
    a play of `backlash_rad` between motor and output; the encoder quantised to `counts_per_rev` (0: not at
    all) and read `latency_s` late."""

    bandwidth_hz: float = math.inf
    accel_max: float = math.inf
    rate_max: float = math.inf
    backlash_rad: float = 0.0
    counts_per_rev: int = 0
    latency_s: float = 0.0


@dataclass(frozen=True)
class PitchParams:
    """The pitch servo: lifts or lowers its axis in the transition time while unloaded; against the load
    N on its axis it needs the torque N * arm_m and slows along its torque-speed line (1 - tau / torque_nm);
    at tau >= torque_nm it stalls, and after stall_fault_s of stalling its node reports PITCH_STALL."""

    torque_nm: float = math.inf
    arm_m: float = 0.05
    stall_fault_s: float = 0.5


IDEAL_LOOP = LoopParams()
XM430_YAW = LoopParams(bandwidth_hz=15.0, accel_max=60.0, rate_max=XM430_NO_LOAD_RAD_S,
                       backlash_rad=math.radians(0.25), counts_per_rev=XM430_COUNTS, latency_s=0.002)
GEARMOTOR_WHEEL = LoopParams(bandwidth_hz=10.0, accel_max=200.0, rate_max=450.0 * 2.0 * math.pi / 60.0,
                             backlash_rad=math.radians(1.0), counts_per_rev=WHEEL_COUNTS, latency_s=0.002)


@dataclass
class PlantParams:
    mu: float = 0.8
    substep_hz: float = 1000.0
    iterations: int = 20
    yaw_torque_nm: float = XM430_STALL_NM
    pitch_transition_s: float | None = None  # None: the build's limits.pitch_transition_s
    pitch_transition_axis: dict = field(default_factory=dict)  # 0-based axis -> its own transition time [s]
    min_body_mass_kg: float = 0.02  # a massless head (head_kg = 0) still needs a dynamic body
    link_radius_m: float = 0.0  # collision shape radius of the links (0 = the centre line)
    physical_obstacles: bool = True
    support: str = "compliant"  # compliant: 3-D static equilibrium on contact springs; lever: along the chain
    tipping: bool = True  # the robot falls when its centre of mass leaves the support polygon
    yaw: LoopParams = XM430_YAW
    wheel: LoopParams = GEARMOTOR_WHEEL
    pitch: PitchParams = PitchParams(torque_nm=XM430_STALL_NM)
    preset: str = "xm430"

    @classmethod
    def ideal(cls, **changes) -> PlantParams:
        """Ideal rate servos, the lever rule and no tipping; `changes` as the dataclass fields."""
        return replace(cls(yaw_torque_nm=3.0, support="lever", tipping=False, yaw=IDEAL_LOOP, wheel=IDEAL_LOOP,
                           pitch=PitchParams(), preset="ideal"), **changes)


PRESETS = {"xm430": PlantParams, "ideal": PlantParams.ideal}


def _loop(doc: str) -> M:
    return M({
        "bandwidth_hz": F("float", None, nullable=True, min=0.1, max=1e4, doc=f"{doc}: velocity-loop bandwidth [Hz]"),
        "accel_max": F("float", None, nullable=True, min=0.01, max=1e6, doc=f"{doc}: acceleration limit [rad/s^2]"),
        "rate_max": F("float", None, nullable=True, min=0.01, max=1e4, doc=f"{doc}: no-load rate [rad/s]"),
        "backlash_rad": F("float", None, nullable=True, min=0.0, max=0.5, doc=f"{doc}: gear play [rad]"),
        "counts_per_rev": F("int", None, nullable=True, min=0, max=2**24, doc=f"{doc}: encoder counts (0: exact)"),
        "latency_s": F("float", None, nullable=True, min=0.0, max=0.5, doc=f"{doc}: feedback latency [s]"),
    }, {})


SCHEMA = M({
    "preset": F("str", "xm430", choices=tuple(PRESETS), doc="xm430: catalogue actuators; ideal: ideal servos, "
                "lever-rule loads, no tipping (every other key overrides the preset's value)"),
    "mu": F("float", None, nullable=True, min=0.0, max=5.0, doc="wheel-ground friction coefficient"),
    "substep_hz": F("float", None, nullable=True, min=50.0, max=20000.0,
                    doc="physics substeps per second of plant time (fixed steps; a remainder carries over)"),
    "iterations": F("int", None, nullable=True, min=1, max=200),
    "yaw_torque_nm": F("float", None, nullable=True, min=0.0, max=1000.0, doc="yaw servo torque limit [N·m]"),
    "pitch_transition_s": F("float", None, nullable=True, min=0.0, max=10.0,
                            doc="override of the build's limits.pitch_transition_s (null = the build's)"),
    "link_radius_m": F("float", None, nullable=True, min=0.0, max=1.0),
    "physical_obstacles": F("bool", None, nullable=True),
    "support": F("str", None, nullable=True, choices=("compliant", "lever"), doc="wheel-load model"),
    "tipping": F("bool", None, nullable=True, doc="the robot can fall"),
    "yaw": _loop("yaw servo"),
    "wheel": _loop("wheel motor"),
    "pitch": M({
        "torque_nm": F("float", None, nullable=True, min=0.0, max=1000.0, doc="pitch servo torque limit [N·m]"),
        "arm_m": F("float", None, nullable=True, min=0.0, max=1.0, doc="pitch servo lever to the wheel [m]"),
        "stall_fault_s": F("float", None, nullable=True, min=0.0, max=60.0, doc="stall time before PITCH_STALL [s]"),
    }, {}),
}, {})


def plant_params(doc: dict) -> PlantParams:
    """A validated `plant:` section (SCHEMA) -> PlantParams: the preset, then every key given."""
    p = PRESETS[doc.get("preset") or "xm430"]()
    top = {k: v for k, v in doc.items() if k not in ("preset", "yaw", "wheel", "pitch") and v is not None}
    sub = {k: replace(getattr(p, k), **{a: b for a, b in (doc.get(k) or {}).items() if b is not None})
           for k in ("yaw", "wheel", "pitch")}
    return replace(p, **top, **sub)
