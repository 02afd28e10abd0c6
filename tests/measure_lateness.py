"""Loop lateness of the daemon with and without mode selection, on python-can's virtual bus with the
stand-in plant (in the same process: its thread competes for the GIL, unlike real nodes).

    python tests/measure_lateness.py --rate 100 --seconds 8 --selection none inline thread process

Prints one JSON line per run: lateness_us / tick_us percentiles, overruns, selections.
"""
import argparse
import json
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import can  # noqa: E402

from amrd import payloads as pl  # noqa: E402
from amrd.runtime.daemon import Daemon  # noqa: E402
from amrd.io.links import make_daemon
from amrd.runtime.ports import NullNet  # noqa: E402
from amrd.testing.standin import StandInPlant
from amrd.testing.lockstep import pose_doc, standin_build as test_build  # noqa: E402


def measure(rate, seconds, selection):
    worker = "inline" if selection == "none" else selection
    b = test_build(worker=worker, control={"rate_hz": rate},
                   safety={"pose_timeout_s": 1.0, "feedback_timeout_s": 1.0, "heartbeat_timeout_s": 2.0})
    ch = b.can.channel
    dbus, pbus = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    plant = StandInPlant(b, pbus)
    net = NullNet(keep=10)
    d = make_daemon(b, can_bus=dbus, net_port=net)
    if selection == "none":
        d.selector.submit = lambda *a, **k: None
    d.open()
    plant.heartbeats()
    plant.start_thread()
    stop = threading.Event()

    def poses():
        i = 0
        while not stop.is_set():
            i += 1
            net.put_pose(pose_doc(plant.w, i))
            net.put_obstacles(pl.parse_obstacles(pl.obstacles_payload([[-0.3, 0.01 * time.monotonic() % 1 - 0.1]], i, time.time())))
            time.sleep(0.01)

    pt = threading.Thread(target=poses, daemon=True)
    pt.start()
    time.sleep(0.3)
    d.run(max_ticks=int(rate * 0.2))  # feedback from every node before the start
    d.handle_command("trajectory", b'{"type":"paper"}')
    d.handle_command("start", b"{}")
    d.run(max_ticks=3)  # applies start
    d.loop.lateness.clear()
    d.tick_ring.clear()
    ov0 = d.loop.overruns
    d.run(until=d.clock.now() + seconds)
    st = d.stats
    out = {"rate_hz": rate, "selection": selection, "worker": d.selector_worker, "state": d.state,
           "ticks": st["ticks"], "overruns": st["overruns"] - ov0,
           "lateness_us": {k: round(st["lateness_us"][k]) for k in ("p50", "p99", "max")},
           "tick_us": {k: round(st["tick_us"][k]) for k in ("p50", "p99", "max")},
           "selections": st["selection"]["count"], "late": st["selection"]["late"],
           "selection_ms": round(st["selection"]["last_ms"], 1)}
    stop.set()
    pt.join(2)
    d.close()
    plant.stop_thread()
    dbus.shutdown()
    pbus.shutdown()
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, nargs="+", default=[100.0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--selection", nargs="+", default=["none", "inline", "thread", "process"])
    a = ap.parse_args()
    for r in a.rate:
        for s in a.selection:
            print(json.dumps(measure(r, a.seconds, s)), flush=True)
