"""Foxglove, live and recorded: the scene of one telemetry document, the MCAP of a HIL run and of
`amrctl record --format mcap` read back with the `mcap` reader, and the live server of `amrctl foxglove`
read by a WebSocket client speaking foxglove.websocket.v1.

Loopback only: zenoh sessions listen/connect on tcp/127.0.0.1:PORT with scouting disabled (`loopback`),
the WebSocket server listens on 127.0.0.1. Every wait is bounded in time.
"""
from __future__ import annotations

import base64
import json
import math
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
zenoh = pytest.importorskip("zenoh")
mcap_reader = pytest.importorskip("mcap.reader")
mcap_protobuf = pytest.importorskip("mcap_protobuf.decoder")

from amrd import payloads  # noqa: E402
from amrd.build.config import as_dict, load_build  # noqa: E402
from amrd.ctl import foxglove_scene as fs  # noqa: E402
from amrd.testing.inprocess import run_amrctl as run  # noqa: E402
from amrd.io.zenoh.config import free_port, loopback  # noqa: E402

BUILD = load_build("paper-n8")
ROOT = Path(__file__).resolve().parents[2]
LIFTED = (2, 3)  # 0-based axes lifted in the documents below


def telemetry(i: int, dt: float = 0.02, t0: float = 0.0) -> dict:
    """A telemetry document with the fields of amrd.runtime.daemon `_telemetry`."""
    t = t0 + i * dt
    n, n_w = BUILD.n, BUILD.n_w
    lifted = [k in LIFTED for k in range(n)]
    return {
        "v": 1, "seq": i + 1, "t": t, "t_ctrl": t, "state": "RUNNING",
        "w": [0.01 * t, 0.001 * math.sin(t), math.pi], "w_d": [0.01 * t, 0.0, math.pi],
        "phi": [0.1 * math.sin(t + k) for k in range(n)],
        "phi_dot": [0.01 * k for k in range(n - 1)] + [None],  # the daemon sends NaN as null
        "rho_dot": [0.5] * n_w, "u": [0.01 * k for k in range(n)] + [0.5] * n_w, "u_scale": 1.0,
        "mode": 3, "mode_label": "lift{3,4}", "lifted": lifted,
        "pitch": ["lifted" if x else "grounded" for x in lifted],
        "s": 0.02, "V": 1.5, "d_min": 0.12, "kappa": math.cos(2 * math.pi * t) - 1, "margin": 0.03,
        "obstacles": [[-0.3, 0.01 * t - 0.1]], "obstacle_vel": [[0.0, 0.01]],
        "faults": [], "stop_reason": "", "pose_age_s": 0.004, "pose_seq": i,
        "timing": {"ticks": i, "overruns": 0, "skipped": 0, "lateness_us": {"p50": 100.0, "p99": 400.0, "max": 900.0},
                   "tick_us": {"p50": 300.0, "p99": 800.0, "max": 1200.0}},
        "selection": {"last_ms": 4.0, "fallback": False, "late": 0, "worker": "inline"},
    }


def _protobuf_class(fds_bytes: bytes, name: str):
    """The message class of `name` from a FileDescriptorSet (a protobuf channel's schema)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    pool, todo = descriptor_pool.DescriptorPool(), list(fds.file)
    for _ in range(len(todo) + 1):  # add the files once their dependencies are in the pool
        if not todo:
            break
        done = {f.name for f in fds.file} - {f.name for f in todo}
        ready = [f for f in todo if set(f.dependency) <= done]
        for f in ready:
            pool.Add(f)
        todo = [f for f in todo if f not in ready]
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode(msg):
    """An SDK message (opaque) -> its protobuf decoding, through the schema the SDK writes."""
    schema = type(msg).get_schema()
    return _protobuf_class(schema.data, schema.name).FromString(msg.encode())


def entity(update, eid: str):
    return next(e for e in update.entities if e.id == eid)


# ------------------------------------------------------------------------------------------ pure scene
def test_scene_one_cube_per_segment_and_axes_coloured_by_pitch():
    outs, _ = fs.telemetry_messages(fs.View(), telemetry(10), BUILD)
    by = {o.topic: o for o in outs}
    assert set(by) == {fs.TOPIC_SCENE, fs.TOPIC_TF, fs.TOPIC_SIGNALS, fs.TOPIC_TELEMETRY}
    sc = decode(by[fs.TOPIC_SCENE].message)
    assert len(entity(sc, "body").cubes) == BUILD.n
    axes = entity(sc, "axes")
    assert len(axes.cylinders) == 2 * BUILD.n  # both wheels of every axis
    cols = axes.lines[0].colors
    pts = axes.lines[0].points
    for i in range(BUILD.n):
        c = cols[2 * i]
        lifted = i in LIFTED
        assert (c.r, c.g) == pytest.approx(fs._LIFTED[:2] if lifted else fs._GROUNDED[:2])
        assert pts[2 * i].z == pytest.approx(BUILD.r_w + (fs.LIFT_DRAW_M if lifted else 0.0))
    assert {"head", "desired", "obstacles", "d_min"} <= {e.id for e in sc.entities}
    assert len(entity(sc, "obstacles").arrows) == 1  # the obstacle moves: its velocity arrow
    tf = decode(by[fs.TOPIC_TF].message)
    assert [x.child_frame_id for x in tf.transforms] == [fs.HEAD, fs.HEAD_DESIRED]
    assert by[fs.TOPIC_SCENE].log_time == round(10 * 0.02 * 1e9)  # stamped with the telemetry's own t


def test_scene_without_pose_or_build_draws_no_body():
    doc = telemetry(1)
    doc["w"] = None
    outs, _ = fs.telemetry_messages(fs.View(), doc, BUILD)
    ids = {e.id for e in decode(outs[0].message).entities}
    assert not ids & {"body", "axes", "head", "d_min"}
    assert fs.TOPIC_TF in {o.topic for o in outs}  # w_d still has a frame
    outs, _ = fs.telemetry_messages(fs.View(), telemetry(1), None)
    ids = {e.id for e in decode(outs[0].message).entities}
    assert {"head", "obstacles"} <= ids and "body" not in ids
    short = telemetry(1)
    short["phi"] = short["phi"][:3]  # phi of another build
    outs, _ = fs.telemetry_messages(fs.View(), short, BUILD)
    assert "body" not in {e.id for e in decode(outs[0].message).entities}


def test_signals_null_for_nan_and_only_schema_fields():
    outs, _ = fs.telemetry_messages(fs.View(), telemetry(5), BUILD)
    sig = next(o.message for o in outs if o.topic == fs.TOPIC_SIGNALS)
    assert set(sig) <= set(fs.SIGNALS_SCHEMA["properties"])
    assert sig["phi_dot"][-1] is None and len(sig["phi"]) == BUILD.n and len(sig["rho_dot"]) == BUILD.n_w
    assert sig["lifted_count"] == len(LIFTED) and sig["timing"]["selection_ms"] == 4.0
    json.dumps(sig, allow_nan=False)  # NaN would not be JSON


def test_timebase_daemon_restart_keeps_time_increasing():
    view, times = fs.View(), []
    for doc in [telemetry(i) for i in range(100)] + [telemetry(i) for i in range(100)]:  # restart at t = 0
        outs, view = fs.telemetry_messages(view, doc, BUILD)
        times.append(outs[0].log_time)
    assert all(b > a for a, b in zip(times, times[1:]))
    assert times[100] - times[99] == round(fs.RESTART_GAP_S * 1e9)
    # an event keeps its own t (on the restarted daemon's clock) ...
    (log,), _ = fs.event_messages(view, {"t": 1.995, "kind": "state", "msg": "x", "detail": {}})
    assert log.log_time == times[-1] + 15_000_000  # the last telemetry is at t = 1.98
    # ... but is never placed before the latest telemetry
    (log,), _ = fs.event_messages(view, {"t": 0.0, "kind": "state", "msg": "x", "detail": {}})
    assert log.log_time == times[-1]
    # a restart within the first second is seen by seq going back
    view, times = fs.View(), []
    for doc in [telemetry(i) for i in range(20)] + [telemetry(i) for i in range(20)]:
        outs, view = fs.telemetry_messages(view, doc, BUILD)
        times.append(outs[0].log_time)
    assert all(b > a for a, b in zip(times, times[1:]))


@pytest.mark.parametrize("doc, level", [
    ({"kind": "state", "msg": "RUNNING -> ESTOP", "detail": {"to": "ESTOP"}}, "Error"),
    ({"kind": "guard", "msg": "stability", "detail": {"guard": "stability"}}, "Warning"),
    ({"kind": "mode_switch", "msg": "t_1: grounded -> lift{1,2}"}, "Debug"),
    ({"kind": "command", "msg": "start: ok"}, "Info"),
])
def test_event_log_levels(doc, level):
    (out,), _ = fs.event_messages(fs.View(), {"t": 1.0, **doc})
    log = decode(out.message)
    assert out.topic == fs.TOPIC_LOG and log.level == getattr(fs.fm.LogLevel, level).value
    assert log.name == f"amrd.{doc['kind']}"


def test_bad_documents_are_counted_not_raised():
    import foxglove

    from amrd.ctl.foxglove_io import FoxgloveSink

    sink = FoxgloveSink(foxglove.Context(), BUILD)
    sink.on_sample("amr/amr1/state", b"\xff not json")
    sink.on_sample("amr/amr1/state", b"[1, 2]")
    sink.on_sample("amr/amr1/state", json.dumps({"t": "soon", "w": ["a", 1, 2], "phi": {"x": 1}}).encode())
    sink.on_sample("amr/amr1/config", json.dumps({"build": {"geometry": "no"}}).encode())
    sink.on_sample("amr/amr1/event", json.dumps({"kind": 3, "t": None, "detail": [1]}).encode())
    assert sink.counts["unreadable"] == 2 and sink.counts["state"] == 1 and sink.counts["event"] == 1
    assert sink.build is BUILD  # an invalid config document does not replace the geometry


# ------------------------------------------------------------------------------------------ MCAP
def read_mcap(path):
    """-> (summary, [(topic, log_time, decoded)]) with the protobuf and JSON messages decoded."""
    with open(path, "rb") as f:
        r = mcap_reader.make_reader(f, decoder_factories=[mcap_protobuf.DecoderFactory()])
        summary = r.get_summary()
        msgs = []
        for schema, ch, m in r.iter_messages(log_time_order=False):
            if ch.message_encoding == "json":
                dec = json.loads(m.data)
            else:
                dec = mcap_protobuf.DecoderFactory().decoder_for(ch.message_encoding, schema)(m.data)
            msgs.append((ch.topic, m.log_time, dec))
        meta = {x.name: x.metadata for x in r.iter_metadata()}
    return summary, msgs, meta


def check_mcap(path, n_state_min: int):
    summary, msgs, meta = read_mcap(path)
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics == {fs.TOPIC_SCENE: "foxglove.SceneUpdate", fs.TOPIC_TF: "foxglove.FrameTransforms",
                      fs.TOPIC_SIGNALS: "amrd.Signals", fs.TOPIC_TELEMETRY: "amrd.Telemetry",
                      fs.TOPIC_LOG: "foxglove.Log"}
    counts = {c.topic: summary.statistics.channel_message_counts.get(cid, 0) for cid, c in summary.channels.items()}
    assert counts[fs.TOPIC_SCENE] == counts[fs.TOPIC_SIGNALS] == counts[fs.TOPIC_TELEMETRY] >= n_state_min
    assert counts[fs.TOPIC_LOG] >= 1
    assert [m[0] for m in msgs].count(fs.TOPIC_SCENE) == counts[fs.TOPIC_SCENE]
    for topic in topics:  # monotonic log times, channel by channel
        lt = [m[1] for m in msgs if m[0] == topic]
        assert all(b >= a for a, b in zip(lt, lt[1:])), topic
    scenes = [m[2] for m in msgs if m[0] == fs.TOPIC_SCENE]
    bodies = [e for s in scenes for e in s.entities if e.id == "body"]
    assert bodies and all(len(b.cubes) == BUILD.n for b in bodies)  # one cube per segment
    sig = [m for m in msgs if m[0] == fs.TOPIC_SIGNALS]
    assert all(s[1] == round(s[2]["t"] * 1e9) for s in sig)  # log time = the telemetry's t
    return counts, msgs, meta


@pytest.mark.hil
def test_hil_report_writes_mcap(tmp_path):
    from hil.run.runner import HilRun, RunOptions

    run = HilRun("paper", RunOptions(duration=1.0, report_dir=str(tmp_path), progress=False))
    m = run.run()
    path = tmp_path / "paper_smooth.mcap"
    assert path.name in m["report"]["files"]
    counts, msgs, meta = check_mcap(path, n_state_min=int(1.0 * BUILD.rate_hz))
    assert meta["amrd"]["source"] == "amr-hil run" and meta["amrd"]["build"] == "paper-n8"
    lt = [x[1] for x in msgs]
    assert all(b >= a for a, b in zip(lt, lt[1:]))  # and across channels, in file order
    now_ns = time.time_ns()  # a lock-step run's virtual wall clock is anchored at the UNIX time of the run
    assert all(abs(x - now_ns) < 60e9 for x in lt), (lt[0], now_ns)
    logs = [x[2] for x in msgs if x[0] == fs.TOPIC_LOG]
    assert any("IDLE -> RUNNING" in x.message for x in logs) and any("daemon closed" in x.message for x in logs)
    states = [x[2]["state"] for x in msgs if x[0] == fs.TOPIC_SIGNALS]
    assert states[0] == "IDLE" and states[-1] == "RUNNING"


class FakeDaemon:
    """A zenoh peer on loopback answering cmd/config and publishing telemetry and events (bounded)."""

    def __init__(self):
        self.port = free_port()
        self.session = zenoh.open(loopback(self.port, listen=True))
        self.queryable = self.session.declare_queryable("amr/amr1/cmd/*", self._on_query)
        self.stop = threading.Event()
        self.thread = None
        self.calls = []  # (verb, body) of every command other than config

    def _on_query(self, q):
        verb = str(q.key_expr).rsplit("/", 1)[-1]
        if verb == "config":
            q.reply(q.key_expr, payloads.reply_ok(as_dict(BUILD)))
            return
        body = q.payload.to_bytes() if q.payload is not None else b""
        self.calls.append((verb, body))
        if verb == "start":
            q.reply(q.key_expr, payloads.reply_ok({"state": "RUNNING"}))
        else:
            q.reply(q.key_expr, payloads.reply_err(f"{verb} refused: reset first"))

    @property
    def args(self):
        return ["-e", f"tcp/127.0.0.1:{self.port}", "--no-multicast-scouting", "--timeout", "1"]

    def publish(self, duration: float, hz: float = 50.0, restart_at: int | None = None, wall: bool = False):
        """`wall`: the documents carry t_wall like the daemon's, and each tick's event is stamped 0.5 ms
        after the telemetry it is published before (the daemon's order within a tick)."""
        def run():
            j = 0
            for i in range(int(duration * hz)):
                if self.stop.is_set():
                    return
                if i == restart_at:
                    j = 0  # the daemon restarted: its clock and seq start again
                    self.session.put("amr/amr1/event", payloads.event_payload(0.0, "state", "daemon open: IDLE"))
                if wall:
                    t_wall = time.time()
                    ev = json.loads(payloads.event_payload(j * 0.02 + 5e-4, "guard", f"at {j}"))
                    self.session.put("amr/amr1/event", payloads.dumps({**ev, "t_wall": t_wall + 5e-4}))
                    self.session.put("amr/amr1/state", payloads.dumps({**telemetry(j), "t_wall": t_wall}))
                    j += 1
                    self.stop.wait(1.0 / hz)
                    continue
                self.session.put("amr/amr1/state", payloads.dumps(telemetry(j)))
                if j % 10 == 0:
                    self.session.put("amr/amr1/event", payloads.event_payload(j * 0.02, "mode_switch", f"at {j}"))
                j += 1
                self.stop.wait(1.0 / hz)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        if self.thread:
            self.thread.join(timeout=5)
        self.queryable.undeclare()
        self.session.close()


@pytest.fixture
def fake():
    d = FakeDaemon()
    yield d
    d.close()




def test_record_mcap_from_the_daemon_keeps_time_increasing_over_a_restart(fake, tmp_path):
    path = tmp_path / "run.mcap"
    fake.publish(duration=2.5, hz=50.0, restart_at=60)
    rc, _, err = run(fake.args + ["record", str(path), "--format", "mcap", "--duration", "2.0"])
    assert rc == 0, err
    assert "recorded" in err and "telemetry" in err
    counts, msgs, meta = check_mcap(path, n_state_min=40)
    assert meta["amrd"]["source"] == "amrctl record"
    tel = [x[2] for x in msgs if x[0] == fs.TOPIC_TELEMETRY]
    assert any(b["t"] < a["t"] for a, b in zip(tel, tel[1:]))  # the restart is in the file ...
    sig = [x[1] for x in msgs if x[0] == fs.TOPIC_SIGNALS]
    assert all(b > a for a, b in zip(sig, sig[1:]))  # ... and its time still increases


def test_record_mcap_log_times_are_utc_and_monotonic_across_channels(fake, tmp_path):
    path = tmp_path / "run.mcap"
    fake.publish(duration=2.5, hz=50.0, wall=True)
    t0 = time.time_ns()
    rc, _, err = run(fake.args + ["record", str(path), "--format", "mcap", "--duration", "2.0"])
    assert rc == 0, err
    _, msgs, meta = read_mcap(path)
    lt = [m[1] for m in msgs]
    assert len([m for m in msgs if m[0] == fs.TOPIC_LOG]) >= 40
    assert all(b >= a for a, b in zip(lt, lt[1:]))  # file order = log-time order, every channel together
    assert all(abs(x - t0) < 60e9 for x in lt)  # UTC, not seconds since the daemon opened
    assert "UTC" in meta["amrd"]["time"]
    sig = [m for m in msgs if m[0] == fs.TOPIC_SIGNALS]
    assert all(s[1] == round(s[2]["t"] * 1e9) for s in sig)  # the signals' t is the log time


def test_record_mcap_unwritable_path_is_one_line(fake, tmp_path):
    path = tmp_path / "no-such-dir" / "run.mcap"
    rc, _, err = run(fake.args + ["record", str(path), "--format", "mcap", "--duration", "0.2"])
    assert rc == 1 and str(path) in err and len(err.strip().splitlines()) == 1


def test_record_default_format_is_still_json_lines(fake, tmp_path):
    path = tmp_path / "run.jsonl"
    fake.publish(duration=1.5)
    rc, _, err = run(fake.args + ["record", str(path), "--duration", "1.0"])
    assert rc == 0, err
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines[0]["key"] == "amr/amr1/config" and any(x["key"] == "amr/amr1/state" for x in lines)


# ------------------------------------------------------------------------------------------ live server
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _wait_listening(port: int, timeout: float) -> bool:
    import socket

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def test_live_server_serves_scene_and_signals_to_a_websocket_client(fake):
    from websockets.sync.client import connect

    port = free_port()
    fake.publish(duration=8.0, hz=50.0)
    res = {}
    th = threading.Thread(target=lambda: res.update(rc=run(fake.args + ["foxglove", "--port", str(port),
                                                                        "--duration", "6"])), daemon=True)
    th.start()
    assert _wait_listening(port, 5.0), "the Foxglove server did not listen within 5 s"
    # the SDK's server speaks foxglove.sdk.v1, the same protocol as foxglove.websocket.v1 under its new name
    with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=5) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels, end = {}, time.monotonic() + 5.0
        while len(channels) < len(fs.TOPICS) and time.monotonic() < end:
            m = ws.recv(timeout=5)
            if isinstance(m, str):
                doc = json.loads(m)
                if doc.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in doc["channels"]})
        assert set(fs.TOPICS) <= set(channels)
        want = {channels[t]["id"]: t for t in (fs.TOPIC_SCENE, fs.TOPIC_SIGNALS)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": k} for k in want]}))
        scene_cls = _protobuf_class(base64.b64decode(channels[fs.TOPIC_SCENE]["schema"]), "foxglove.SceneUpdate")
        got, end = {}, time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < end:
            m = ws.recv(timeout=5)
            if isinstance(m, bytes) and m[0] == 0x01:  # MessageData: opcode, subscription id, log time, payload
                sub, log_time = struct.unpack_from("<IQ", m, 1)
                got[want[sub]] = (log_time, m[13:])
    th.join(timeout=10)
    assert res.get("rc", (None,))[0] == 0, res
    assert set(got) == {fs.TOPIC_SCENE, fs.TOPIC_SIGNALS}
    sig = json.loads(got[fs.TOPIC_SIGNALS][1])
    assert got[fs.TOPIC_SIGNALS][0] == round(sig["t"] * 1e9) and sig["state"] == "RUNNING"
    scene = scene_cls.FromString(got[fs.TOPIC_SCENE][1])
    body = next(e for e in scene.entities if e.id == "body")
    assert len(body.cubes) == BUILD.n
    assert "ws://127.0.0.1:" in res["rc"][1]


def _service_call(ws, service_id: int, call_id: int, body: bytes) -> None:
    enc = b"json"
    ws.send(struct.pack("<BIII", 0x02, service_id, call_id, len(enc)) + enc + body)


def _until(ws, pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = ws.recv(timeout=timeout)
        r = pred(m)
        if r is not None:
            return r
    return None


def test_live_server_services_parameters_and_scene_rate(fake):
    """The operator's verbs as services (through the daemon's command path), the build as read-only
    parameters, and the scene at --scene-hz while the signals carry every document."""
    from websockets.sync.client import connect

    port = free_port()
    fake.publish(duration=9.0, hz=50.0)
    res = {}
    th = threading.Thread(target=lambda: res.update(rc=run(fake.args + ["foxglove", "--port", str(port),
                                                                        "--duration", "7", "--scene-hz", "10"])),
                          daemon=True)
    th.start()
    if not _wait_listening(port, 5.0):
        th.join(timeout=10)
        pytest.fail(f"the Foxglove server did not listen on {port} within 5 s: {res}")
    with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=5) as ws:
        info, services, channels = {}, {}, {}
        end = time.monotonic() + 5.0
        while (not info or not services or len(channels) < len(fs.TOPICS)) and time.monotonic() < end:
            m = ws.recv(timeout=5)
            if isinstance(m, str):
                doc = json.loads(m)
                if doc.get("op") == "serverInfo":
                    info = doc
                elif doc.get("op") == "advertiseServices":
                    services.update({x["name"]: x for x in doc["services"]})
                elif doc.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in doc["channels"]})
        assert {"services", "parameters"} <= set(info["capabilities"]), info
        assert {"/amr/start", "/amr/stop", "/amr/estop", "/amr/reset", "/amr/home"} <= set(services)
        # a service call is the daemon's command: an accepted one returns its result ...
        _service_call(ws, services["/amr/start"]["id"], 7, b"{}")
        ok = _until(ws, lambda m: m if isinstance(m, bytes) and m[0] == 0x03 else None)
        assert ok is not None
        sid, cid, n = struct.unpack_from("<III", ok, 1)
        assert (sid, cid) == (services["/amr/start"]["id"], 7)
        assert json.loads(ok[13 + n:]) == {"ok": True, "result": {"state": "RUNNING"}}
        # ... a refused one fails with the daemon's reason
        _service_call(ws, services["/amr/reset"]["id"], 8, b"")
        fail = _until(ws, lambda m: json.loads(m) if isinstance(m, str) and json.loads(m).get("op") ==
                      "serviceCallFailure" else None)
        assert fail["callId"] == 8 and "reset refused" in fail["message"]
        assert [v for v, _ in fake.calls] == ["start", "reset"]
        # the build as parameters, read-only
        ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "p1"}))
        pv = _until(ws, lambda m: json.loads(m) if isinstance(m, str) and json.loads(m).get("op") ==
                    "parameterValues" else None)
        params = {p["name"]: p.get("value") for p in pv["parameters"]}
        assert params["build.control.rate_hz"] == BUILD.rate_hz and "build.limits.joint_angle" in params
        ws.send(json.dumps({"op": "setParameters", "parameters": [{"name": "build.control.rate_hz", "value": 1.0}],
                            "id": "p2"}))
        pv = _until(ws, lambda m: json.loads(m) if isinstance(m, str) and json.loads(m).get("id") == "p2" else None)
        assert pv is None or {p["name"]: p.get("value") for p in pv["parameters"]}.get(
            "build.control.rate_hz") == BUILD.rate_hz
        # the scene at 10 Hz, the signals at the telemetry's 50 Hz
        want = {channels[t]["id"]: t for t in (fs.TOPIC_SCENE, fs.TOPIC_SIGNALS)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": k} for k in want]}))
        counts = {fs.TOPIC_SCENE: 0, fs.TOPIC_SIGNALS: 0}
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            m = ws.recv(timeout=5)
            if isinstance(m, bytes) and m[0] == 0x01:
                counts[want[struct.unpack_from("<I", m, 1)[0]]] += 1
    th.join(timeout=10)
    assert res.get("rc", (None,))[0] == 0, res
    ratio = counts[fs.TOPIC_SCENE] / max(1, counts[fs.TOPIC_SIGNALS])
    assert counts[fs.TOPIC_SIGNALS] > 50 and 0.1 < ratio < 0.3, counts  # 10 Hz / 50 Hz = 0.2


def test_scene_rate_and_the_plan_ahead():
    view, scenes = fs.View(), 0
    for i in range(100):  # 2 s at 50 Hz
        outs, view = fs.telemetry_messages(view, telemetry(i), BUILD, scene_hz=10.0)
        scenes += sum(o.topic == fs.TOPIC_SCENE for o in outs)
        assert sum(o.topic == fs.TOPIC_SIGNALS for o in outs) == 1
    assert scenes == 20
    plan = {"kind": "plan", "msg": "desired head path ahead", "t": 2.0,
            "detail": {"t_ctrl": 2.0, "step_s": 0.2, "points": [[2.0 + 0.2 * k, -0.02 * k, 0.0] for k in range(50)]}}
    outs, view = fs.event_messages(view, plan)
    assert outs == [] and len(view.plan) == 50  # no log line: the plan is drawn
    outs, view = fs.telemetry_messages(view, {**telemetry(150), "t_ctrl": 5.0}, BUILD)
    ahead = entity(decode(outs[0].message), "desired").lines[0].points
    assert len(ahead) == 35 and ahead[0].x == pytest.approx(-0.02 * 15)  # from t_ctrl = 5 s on, not behind it
    outs, view = fs.telemetry_messages(view, {**telemetry(151), "t_ctrl": None, "state": "STOPPED"}, BUILD)
    assert view.plan == ()  # not running: no path ahead


def test_live_server_port_in_use_is_one_line(fake):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        rc, _, err = run(fake.args + ["foxglove", "--port", str(port), "--duration", "0.5"])
    assert rc == 1 and "--port" in err and len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------ packaging
def test_without_the_sdk_the_error_names_the_extra(monkeypatch, fake):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove -> ImportError
    rc, _, err = run(fake.args + ["foxglove", "--duration", "0.2"])
    assert rc == 1 and "pip install 'amrd[foxglove]'" in err and len(err.strip().splitlines()) == 1


def test_the_daemon_does_not_import_the_sdk():
    code = "import sys, amrd.runtime.daemon, amrd.cli.main; sys.exit('foxglove' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, timeout=120,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr.decode()


def test_layout_names_only_published_topics_and_fields():
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout)
    import re

    paths = set(re.findall(r'"(/amr/[a-z_]+)((?:\.[A-Za-z_]+)*)', text))
    assert paths, "the layout refers to no /amr/ topic"
    for topic, fields in paths:
        assert topic in fs.TOPICS, topic
        if topic == fs.TOPIC_SIGNALS and fields:
            assert fields.split(".")[1] in fs.SIGNALS_SCHEMA["properties"], fields


def test_hil_without_the_sdk_reports_why_and_goes_on(monkeypatch, tmp_path):
    from types import SimpleNamespace

    import hil.results.mcap as hm

    monkeypatch.setitem(sys.modules, "foxglove", None)
    run = SimpleNamespace(o=SimpleNamespace(report_dir=str(tmp_path), soak=False), sc=SimpleNamespace(name="paper"),
                          build=BUILD, daemon=SimpleNamespace(events=[], last_telemetry=None))
    hm.tap(run, telemetry(0))
    hm.tap(run, telemetry(1))
    path, why = hm.close(run)
    assert path is None and "amrd[foxglove]" in why
    assert not list(tmp_path.iterdir())
