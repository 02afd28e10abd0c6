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
        sample; grip per axis, the motor rate per driven wheel (Python floats). The sums in Python floats, wheel by
        wheel in the wheels' order (the same additions as one at a time into the dictionaries); a link's attitude
        read once for its wheels."""
        r_w = self.r_w
        sl, sa = self.slip, self.sample
        lat, trav, vmax, roll = sl["lateral_m"], sl["travel_m"], sl["lat_speed_max"], sl["rolling_m"]
        s_lat, s_trav, s_vmax = sa["lateral_m"], sa["travel_m"], sa["lat_speed_max"]
        links, velocity_at, angle = self.links, cm.velocity_at, cm.angle
        trig = {}  # axis -> (cos, sin) of its link's attitude
        for wh in self.wheels:
            ax = wh.axis
            if grip[ax] < 0.5:
                continue
            body = links[ax]
            vx, vy = velocity_at(body, wh.local)
            cs = trig.get(ax)
            if cs is None:
                a = angle(body)
                cs = trig[ax] = (math.cos(a), math.sin(a))
            c, s = cs
            v_lat = -vx * s + vy * c
            d_lat, d_trav, v_abs = abs(v_lat) * dt, math.hypot(vx, vy) * dt, abs(v_lat)
            lat += d_lat
            trav += d_trav
            vmax = max(vmax, v_abs)
            s_lat += d_lat
            s_trav += d_trav
            s_vmax = max(s_vmax, v_abs)
            if wh.active is not None:
                roll += abs(vx * c + vy * s + r_w * wheel_rate[wh.active]) * dt
        sl["lateral_m"], sl["travel_m"], sl["lat_speed_max"], sl["rolling_m"] = lat, trav, vmax, roll
        sa["lateral_m"], sa["travel_m"], sa["lat_speed_max"] = s_lat, s_trav, s_vmax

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
