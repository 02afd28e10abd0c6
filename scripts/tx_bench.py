"""Cost per tick of the CAN link's write (the daemon tick's `write` phase): `CanLink.write(cmd, tick, now)` timed
with perf_counter (wall) and thread_time (CPU), the frames drained from the peer ends between ticks (untimed).

Rows: paper-n8 at 100 Hz on classic CAN, paper-n8 at 500 Hz on CAN FD, the n16 scaling at 500 Hz on CAN FD over
two buses (nodes 1-8 / 9-16), as `amrd bench`'s robot rows build them. Buses: the HIL's cross-process SocketBus
pair (what `amr-hil run --nodes process` and the robot rows use; two pairs as a MultiBus), and
python-can's own SocketcanBus over an AF_UNIX datagram socket standing in for its raw CAN socket (the robot's
send path; no vcan needed). `--thrash MB` touches that much memory between two ticks (as 10 ms of other work
would: the write runs with cold caches at 100 Hz).

    python scripts/tx_bench.py [--ticks 3000] [--thrash 4] [--json]
    python scripts/tx_bench.py --compare OTHER_TREE [--rounds 3]   # another checkout (its amrd, hil and
        firmware_protocol on PYTHONPATH) and this one, alternated in turns of subprocesses
    python scripts/tx_bench.py --compare OTHER_TREE --robot 8      # the real-time robot rows' write phase
        (amrd.bench.robot.run_row, the daemon's own split) of both trees, alternated
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time

import can
import numpy as np

ROWS = (("n8_100hz_classic", 8, 100, False, False), ("n8_500hz_fd", 8, 500, True, False),
        ("n16_500hz_fd_2bus", 16, 500, True, True))
HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def socketcan_standin(sock):
    """python-can's SocketcanBus (its send as on the robot) over a stand-in socket."""
    from can.interfaces.socketcan import SocketcanBus

    bus = SocketcanBus.__new__(SocketcanBus)
    bus.socket, bus.channel, bus._bcm_sockets, bus._is_filtered = sock, "can0", {}, False
    bus._can_protocol = can.CanProtocol.CAN_FD
    bus._periodic_tasks, bus._filters, bus._is_shutdown = [], None, False
    return bus


def rig(b, kind):
    from amrd.testing.socketbus import SocketBus, socket_pair
    from hil.procs.xbus import multi

    ends, peers = [], []
    for _ in (b.can.buses or [None]):
        if kind == "socketbus":
            m, c = socket_pair()
            ends.append(SocketBus(m))
        else:
            m, c = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
            for s in (m, c):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            ends.append(socketcan_standin(m))
        peers.append(c)
    raw = multi(ends, b) if b.can.buses else ends[0]
    return raw, ends, peers


def drain(peers):
    for p in peers:
        while True:
            try:
                p.recv(256, socket.MSG_DONTWAIT)
            except BlockingIOError:
                break


def build(n, hz, fd, two):
    from amrd.bench.robot import row_build, two_buses
    from amrd.build.config import parse_build

    return parse_build(row_build(n, hz, fd, two_buses(n) if two else None))


def measure(ticks: int, thrash_mb: float) -> dict:
    from amrd.io.can.link import CanLink
    from amrd.runtime.ports import ActuatorCommand

    try:  # this tree: the stand-in SocketcanBus taken for one on a raw CAN socket (the robot's send path)
        from amrd.io.can import fasttx
        fasttx.socketcan_socket = lambda bus: getattr(bus, "socket", None) if type(bus).__name__ == "SocketcanBus" else None
    except ImportError:  # a tree without the fast path (--compare): python-can's send, as on the robot there
        pass
    junk = np.zeros(int(thrash_mb * (1 << 20)) // 8) if thrash_mb else None
    out = {}
    rng = np.random.default_rng(0)
    pc, tt = time.perf_counter_ns, time.thread_time_ns
    for name, n, hz, fd, two in ROWS:
        b = build(n, hz, fd, two)
        cmds = [ActuatorCommand(rng.uniform(-1, 1, b.n), rng.uniform(-10, 10, b.n_w), np.zeros(b.n, bool), True)
                for _ in range(64)]
        for kind in ("socketbus", "socketcan"):
            bus, ends, peers = rig(b, kind)
            link = CanLink(b, bus=bus)
            link.open(0.0)
            w, c = np.empty(ticks), np.empty(ticks)
            for t in range(ticks):
                cmd = cmds[t % 64]
                t0, c0 = pc(), tt()
                link.write(cmd, t, t / hz)
                w[t], c[t] = pc() - t0, tt() - c0
                drain(peers)
                if junk is not None:
                    junk[::8] += 1.0
            if link.counters["tx_errors"]:
                raise RuntimeError(f"{name} {kind}: {link.counters['tx_errors']} sends failed")
            link.close()
            for e in ends:
                e.shutdown()
            for p in peers:
                p.close()
            out[f"{name}/{kind}"] = {"wall": [float(np.percentile(w, 50)) / 1e3, float(np.percentile(w, 99)) / 1e3],
                                     "cpu": [float(np.percentile(c, 50)) / 1e3, float(np.percentile(c, 99)) / 1e3],
                                     "frames": link.counters["tx_frames"]}
    return out


ROBOT = r"""
import json, sys
from amrd.bench.robot import run_row, two_buses
name, n, hz, fd, two, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4] == "1", sys.argv[5] == "1", float(sys.argv[6])
r = run_row(name, n, hz, fd, two_buses(n) if two else None, seconds)
print(json.dumps({k: r.get(k) for k in ("tick_split_us", "missed_fraction", "cpu", "error", "final_state")}))
"""


def compare(other: str, rounds: int, args) -> None:
    trees = {"before": os.path.abspath(other), "after": HERE}
    runs: dict = {"before": [], "after": []}
    for r in range(rounds):
        for which in (("before", "after") if r % 2 == 0 else ("after", "before")):
            env = dict(os.environ, PYTHONPATH=trees[which])
            argv = [sys.executable, os.path.abspath(__file__), "--json", "--ticks", str(args.ticks),
                    "--thrash", str(args.thrash)]
            p = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900, cwd="/tmp")
            if p.returncode:
                raise SystemExit(f"{which}: {p.stderr.strip().splitlines()[-1:]}")
            runs[which].append(json.loads(p.stdout.strip().splitlines()[-1]))
    print(f"write per tick [us], p50/p99, median of {rounds} runs each, before -> after (cpu p50 ratio)")
    for key in runs["after"][0]:
        row = {}
        for which in runs:
            row[which] = {q: [statistics.median(x[key][q][i] for x in runs[which]) for i in (0, 1)] for q in ("wall", "cpu")}
        a, b = row["before"], row["after"]
        print(f"  {key:30s} wall {a['wall'][0]:6.1f}/{a['wall'][1]:6.1f} -> {b['wall'][0]:6.1f}/{b['wall'][1]:6.1f}   "
              f"cpu {a['cpu'][0]:6.1f}/{a['cpu'][1]:6.1f} -> {b['cpu'][0]:6.1f}/{b['cpu'][1]:6.1f}  "
              f"({b['cpu'][0] / a['cpu'][0]:.2f})")


def compare_robot(other: str, rounds: int, seconds: float) -> None:
    trees = {"before": os.path.abspath(other), "after": HERE}
    print(f"robot rows (real time, {seconds:g} s each): write phase wall p50/p99 (cpu p50/p99) [us]; whole tick")
    for r in range(rounds):
        for name, n, hz, fd, two in ROWS:
            for which in (("before", "after") if r % 2 == 0 else ("after", "before")):
                env = dict(os.environ, PYTHONPATH=trees[which])
                p = subprocess.run([sys.executable, "-c", ROBOT, name, str(n), str(hz), "1" if fd else "0",
                                    "1" if two else "0", str(seconds)], env=env, capture_output=True, text=True,
                                   timeout=seconds + 600, cwd="/tmp")
                try:
                    m = json.loads(p.stdout.strip().splitlines()[-1])
                except (ValueError, IndexError):
                    print(f"  {name:20s} {which:6s} failed: {p.stderr.strip().splitlines()[-1:]}")
                    continue
                if m.get("error"):
                    print(f"  {name:20s} {which:6s} error: {m['error']}")
                    continue
                w, t = m["tick_split_us"]["write"], m["tick_split_us"]["tick"]
                print(f"  {name:20s} {which:6s} write {w['wall']['p50']:5.0f}/{w['wall']['p99']:5.0f} "
                      f"({w['cpu']['p50']:5.0f}/{w['cpu']['p99']:5.0f})  tick {t['wall']['p50']:5.0f}/{t['wall']['p99']:5.0f}"
                      f"  missed {100 * m['missed_fraction']:.2f} %  {m['final_state']}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--thrash", type=float, default=0.0, help="MB of memory touched between two ticks")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--compare", metavar="OTHER_TREE")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--robot", type=float, metavar="SECONDS", help="with --compare: the real-time robot rows")
    args = ap.parse_args()
    if args.compare and args.robot:
        compare_robot(args.compare, args.rounds, args.robot)
    elif args.compare:
        compare(args.compare, args.rounds, args)
    else:
        out = measure(args.ticks, args.thrash)
        if args.json:
            print(json.dumps(out))
        else:
            for k, v in out.items():
                print(f"{k:30s} wall {v['wall'][0]:6.1f}/{v['wall'][1]:6.1f}  cpu {v['cpu'][0]:6.1f}/{v['cpu'][1]:6.1f} us")


if __name__ == "__main__":
    main()
