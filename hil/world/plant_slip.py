"""The plant's slip meter: how far the grounded wheels' contacts (grip >= 0.5) slide sideways, how far they
travel and how much they slip along their rolling direction, over the whole run (`summary`) and since the last
`take_sample` (with whether any axis was lifting or lowering in that time)."""
from __future__ import annotations

import math

from hil.world import chipmunk as cm


def _empty_sample() -> dict:
    return {"lateral_m": 0.0, "travel_m": 0.0, "lat_speed_max": 0.0, "transition": False}


class SlipMeter:
    def __init__(self, r_w: float, links, wheels):
        self.r_w, self.links, self.wheels = r_w, links, wheels
        self.slip = {"lateral_m": 0.0, "rolling_m": 0.0, "travel_m": 0.0, "lat_speed_max": 0.0}  # the whole run
        self.sample = _empty_sample()  # since the last `take_sample`

    def accumulate(self, dt: float, grip: list, wheel_rate: list) -> None:
        """Sample the grounded wheels' ground velocities and integrate the slip over the `dt` since the last
        sample; grip per axis, the motor rate per driven wheel (Python floats)."""
        r_w = self.r_w
        sl, sa = self.slip, self.sample
        for wh in self.wheels:
            if grip[wh.axis] < 0.5:
                continue
            body = self.links[wh.axis]
            vx, vy = cm.velocity_at(body, wh.local)
            a = cm.angle(body)
            c, s = math.cos(a), math.sin(a)
            v_roll = vx * c + vy * s
            v_lat = -vx * s + vy * c
            for acc in (sl, sa):
                acc["lateral_m"] += abs(v_lat) * dt
                acc["travel_m"] += math.hypot(vx, vy) * dt
                acc["lat_speed_max"] = max(acc["lat_speed_max"], abs(v_lat))
            if wh.active is not None:
                sl["rolling_m"] += abs(v_roll + r_w * wheel_rate[wh.active]) * dt

    def take_sample(self) -> dict:
        """The slip since the previous call (lateral_m, travel_m, lat_speed_max, transition); starts the next."""
        s, self.sample = self.sample, _empty_sample()
        return s

    def summary(self) -> dict:
        sl = self.slip
        travel = max(sl["travel_m"], 1e-12)
        return {
            "lateral_slip_ratio": sl["lateral_m"] / travel,
            "rolling_slip_ratio": sl["rolling_m"] / travel,
            "lateral_slip_speed_max": sl["lat_speed_max"],
            "wheel_travel_m": sl["travel_m"],
        }
