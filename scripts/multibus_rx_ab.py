"""Old (per-frame round-robin) and new (pending run) MultiBus in one process, alternated per repetition: CPU per
frame (time.thread_time_ns, medians) of taking a tick's frames (recv_nowait until None) and of CanLink.read of
them, over two SocketBus pairs (paper-n8 split 4+4)."""
import importlib.util, json, os, statistics, sys, time
sys.path.insert(0, os.path.join(os.environ["PYTHONPATH"], "scripts"))
import rx_bench
from amrd.io.can import multi as new_multi
from amrd.io.can.link import CanLink
from amrd.testing.socketbus import SocketBus, socket_pair
from firmware_protocol.routing import Router
import firmware_protocol as fp
spec = importlib.util.spec_from_file_location("old_multi", "/tmp/old_multi_multirx.py")
old_multi = importlib.util.module_from_spec(spec); spec.loader.exec_module(old_multi)
reps = int(sys.argv[1])
res = {}
for fd in (True, False):
    b0 = rx_bench.load_build("paper-n8").with_changes(can={"fd": fd})
    b = b0.with_changes(can={"buses": [{"channel": "can0", "nodes": list(b0.node_ids[:4])},
                                       {"channel": "can1", "nodes": list(b0.node_ids[4:])}]})
    groups = [x["nodes"] for x in b.can.buses]
    proto = fp.protocol(2 if fd else 1)
    arms = {}
    for name, mod in (("old", old_multi), ("new", new_multi)):
        pairs = [socket_pair() for _ in range(2)]
        mine = mod.MultiBus([(f"can{k}", SocketBus(x)) for k, (x, _) in enumerate(pairs)], Router(proto, groups), fd=fd)
        peer = new_multi.MultiBus([(f"can{k}", SocketBus(y)) for k, (_, y) in enumerate(pairs)], Router(proto, groups), fd=fd)
        link = CanLink(b, bus=mine); link.open(time.time())
        arms[name] = (mine, peer, link)
    frames = rx_bench.tick_frames(b, fd); n = len(frames)
    take = {k: [] for k in arms}; read = {k: [] for k in arms}
    take["direct"] = []
    pairs = [socket_pair() for _ in range(2)]
    dmine = [SocketBus(x) for x, _ in pairs]
    dpeer = new_multi.MultiBus([(f"can{k}", SocketBus(y)) for k, (_, y) in enumerate(pairs)], Router(proto, groups), fd=fd)
    dtakes = [x.recv_nowait for x in dmine]
    tt = time.thread_time_ns; t = time.time()
    for r in range(reps):
        for k in (("old", "new") if r % 2 else ("new", "old")):
            mine, peer, link = arms[k]
            for m in frames: peer.send(m)
            got = 0; t0 = tt()
            while mine.recv_nowait() is not None: got += 1
            take[k].append((tt() - t0) / n / 1e3)
            assert got == n, (k, got)
            for m in frames: peer.send(m)
            t += 0.01; t0 = tt(); link.read(t); read[k].append((tt() - t0) / n / 1e3)
        for m in frames: dpeer.send(m)
        got = 0; t0 = tt()
        for tk in dtakes:
            while tk() is not None: got += 1
        take["direct"].append((tt() - t0) / n / 1e3)
        assert got == n
    for k, (mine, peer, link) in arms.items():
        assert link.counters["rx_frames"] == reps * n
        mine.shutdown(); peer.shutdown()
    res["fd" if fd else "classic"] = {"frames": n, **{f"take_{k}_us": round(statistics.median(v), 2) for k, v in take.items()},
                                      **{f"read_{k}_us": round(statistics.median(v), 2) for k, v in read.items()}}
print(json.dumps(res))
