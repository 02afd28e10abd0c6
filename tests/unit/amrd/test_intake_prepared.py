"""An obstacles sample's arrays made by the receiving thread (Sample.prepared, amrd.runtime.intake.obstacle_arrays)
give the tick exactly what it makes itself from the document; the zenoh link prepares them, and a sample it
cannot prepare is counted as bad, never handed to the loop."""
import json
import time

import numpy as np

from amrd import payloads as pl
from amrd.build.config import load_build
from amrd.io.zenoh.link import ZenohLink
from amrd.runtime.intake import Intake, obstacle_arrays
from amrd.runtime.ports import Sample


class _Wall:
    def now(self):
        return time.time()


class _Net:
    def __init__(self):
        self.o = None

    def latest_pose(self):
        return None

    def latest_obstacles(self):
        return self.o

    def counters(self):
        return {}


class _Payload:
    def __init__(self, b: bytes):
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Zsample:
    def __init__(self, doc):
        self.payload = _Payload(json.dumps(doc).encode())


def _docs(k=6):
    rng = np.random.default_rng(3)
    out = []
    for i in range(k):
        obs = [{"id": f"o{j}", "p": rng.uniform(-2, 2, 2).tolist(), **({"radius": float(rng.uniform(0, 0.3))} if j % 2 else {})}
               for j in range(1 + i % 3)]
        out.append(pl.parse_obstacles(json.dumps({"v": 1, "seq": i + 1, "stamp": 1.0 + i, "obstacles": obs}).encode()))
    return out


def test_prepared_arrays_equal_the_ticks_own():
    build = load_build("paper-n8")
    a, b = Intake(build, _Wall()), Intake(build, _Wall())
    na, nb = _Net(), _Net()
    for i, doc in enumerate(_docs()):
        na.o = Sample(i + 1, doc)  # the tick makes the arrays
        nb.o = Sample(i + 1, doc, prepared=obstacle_arrays(doc))  # the receiving thread did
        now = 10.0 + 0.01 * i
        a.read(na, now, True)
        b.read(nb, now, True)
        for name in ("obstacles", "obstacle_radius", "obstacle_vel"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    assert a.obstacles.shape[1] == 2 and (a.obstacle_radius >= 0).all()


def test_the_link_prepares_and_refuses():
    link = ZenohLink(None, "r1")
    doc = {"v": 1, "seq": 1, "stamp": 1.0, "obstacles": [{"id": "a", "p": [1.0, 2.0], "radius": 0.2}, {"p": [3.0, 4.0]}]}
    link._on_obstacles(_Zsample(doc))
    s = link.latest_obstacles()
    pos, radii = s.prepared
    assert pos.tolist() == [[1.0, 2.0], [3.0, 4.0]] and radii.tolist() == [0.2, 0.0]
    link._on_obstacles(_Zsample({"v": 1, "obstacles": [{"p": [1.0]}]}))  # malformed: counted, the last good kept
    assert link.counters()["obstacles_bad"] == 1 and link.latest_obstacles() is s
