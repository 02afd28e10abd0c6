"""Adversarial input probes: type-confused commands and malformed build files; prints a markdown table.

    python scripts/adversary_input.py [--fuzz N] [--seed S] [--no-subprocess]

Rows: what was sent, how many, what is expected, what was observed. Probes go through the same entry points
as the daemon and the CLI: `payloads.parse_pose` / `parse_obstacles` (what the zenoh link calls),
`Daemon.handle_command` (what the queryable calls) on a lock-step daemon with the stand-in plant of the tests
(python-can virtual bus, no network), and `amrd check-config` / `amrd run` as processes on bad build files
(`run` exits at the config check, before any bus or network is opened). Everything stays in this process
or its children; temporary files go to a fresh temporary directory that is removed at the end.
"""
from __future__ import annotations

import argparse
import copy
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import yaml  # noqa: E402

from amrd import payloads as pl  # noqa: E402
from amrd.build.config import ConfigError, load_build, parse_build, shipped_builds  # noqa: E402

MAX_LINE = 300
ROWS: list[tuple[str, int, str, str]] = []


def row(sent: str, n: int, expected: str, observed: str) -> None:
    ROWS.append((sent, n, expected, observed))


def classify_payload(fn, data) -> tuple[str, int]:
    """('ok' | 'error' | 'crash:<type>', message length)."""
    try:
        fn(data)
        return "ok", 0
    except pl.PayloadError as e:
        m = str(e)
        return ("error" if "\n" not in m else "multiline"), len(m)
    except Exception as e:  # the defect this probe looks for
        return f"crash:{type(e).__name__}", len(str(e))


def tally(results) -> str:
    counts: dict[str, int] = {}
    for r, _ in results:
        counts[r] = counts.get(r, 0) + 1
    longest = max((n for _, n in results), default=0)
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + f"; longest message {longest} chars"


# ------------------------------------------------------------------ payloads

def probe_payloads(rng: random.Random, n_fuzz: int) -> None:
    pose = {"v": 1, "seq": 1, "stamp": 10.0, "w": [0.1, 0.2, 3.0]}
    bad_v = [True, False, 1.0, "1", [1], None, 2]
    res = [classify_payload(pl.parse_pose, json.dumps({**pose, "v": v}).encode()) for v in bad_v]
    row("pose with `v` = true, false, 1.0, \"1\", [1], null, 2", len(res), "all refused (PayloadError naming pose.v)",
        tally(res))
    sent = []
    for field in ("seq", "stamp", "w0", "w1", "w2"):
        for b in (True, False):
            d = copy.deepcopy(pose)
            if field.startswith("w"):
                d["w"][int(field[1])] = b
            else:
                d[field] = b
            sent.append(json.dumps(d).encode())
    sent += [json.dumps({**pose, "seq": x}).encode() for x in (1.0, 2.5, -1)]
    res = [classify_payload(pl.parse_pose, s) for s in sent]
    row("pose with a bool for seq/stamp/w[i]; seq 1.0, 2.5, -1", len(res), "all refused", tally(res))
    obs = {"v": 1, "seq": 1, "stamp": 1.0, "obstacles": [{"id": "a", "p": [0.1, 0.2], "vel": [0.0, 0.0]}]}
    sent = []
    for path in (("v",), ("seq",), ("stamp",), ("obstacles", 0, "p", 0), ("obstacles", 0, "vel", 1)):
        d = copy.deepcopy(obs)
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = True
        sent.append(json.dumps(d).encode())
    sent.append(json.dumps({**obs, "v": 1.0}).encode())
    res = [classify_payload(pl.parse_obstacles, s) for s in sent]
    row("obstacles with a bool for v/seq/stamp/p/vel; v 1.0", len(res), "all refused", tally(res))
    sent = [b'{"v":1,"v":1,"w":[0,0,0]}', b'{"v":1,"seq":' + b"9" * 5000 + b',"w":[0,0,0]}',
            b'{"v":1,"w":[' + b"9" * 400 + b',0,0]}', json.dumps({**pose, "w": ["x" * 60000, 0, 0]}).encode()[:65000],
            b"\xff\xfe{}", b"[" * 5000, b'{"v":1,"w":[NaN,0,0]}', b'{"v":1,"w":[1e999,0,0]}']
    res = [classify_payload(pl.parse_pose, s) for s in sent]
    row("pose: duplicate field, 5000-digit int, 400-digit coordinate, 60 kB string, UTF-16, 5000 `[`, NaN, 1e999",
        len(res), "all refused, one line < 300 chars", tally(res))
    res = [classify_payload(pl.parse_pose, fuzz_json(rng, pose)) for _ in range(n_fuzz)]
    res += [classify_payload(pl.parse_obstacles, fuzz_json(rng, obs)) for _ in range(n_fuzz)]
    row(f"random mutations of a valid pose and obstacle document (seed {SEED})", len(res),
        "ok or PayloadError, never another exception", tally(res))


SCALARS = [True, False, None, 0, 1, -1, 1.0, 0.5, 2**63, 2**70, -(2**64), 1e308, "", "x", "1", "true", [], {}]


def fuzz_json(rng: random.Random, base: dict) -> bytes:
    d = copy.deepcopy(base)
    for _ in range(rng.randint(1, 3)):
        node, key = _pick(rng, d)
        op = rng.random()
        if op < 0.6:
            node[key] = rng.choice(SCALARS + [[rng.choice(SCALARS)] * rng.randint(0, 4)])
        elif op < 0.8 and isinstance(node, dict):
            node.pop(key, None)
        elif isinstance(node, dict):
            node[rng.choice(["x", "id", "vel", "v", "W", "seq "])] = rng.choice(SCALARS)
    s = json.dumps(d, allow_nan=True).encode()
    if rng.random() < 0.2:
        i = rng.randrange(len(s))
        s = s[:i] + bytes([rng.randrange(256)]) + s[i + 1:]
    return s


def _pick(rng, d):
    node, key = d, rng.choice(list(d)) if d else "v"
    for _ in range(4):
        child = node.get(key) if isinstance(node, dict) else node[key] if key < len(node) else None
        if isinstance(child, dict) and child and rng.random() < 0.6:
            node, key = child, rng.choice(list(child))
        elif isinstance(child, list) and child and rng.random() < 0.6:
            node, key = child, rng.randrange(len(child))
        else:
            break
    return node, key


# ------------------------------------------------------------------ commands through the daemon

def probe_commands(rng: random.Random, n_fuzz: int) -> None:
    from amrd.testing.lockstep import LockStep, standin_build as test_build

    h = LockStep(test_build())
    try:
        h.step(5)
        started = 0
        bodies = [b'{"v": true}', b'{"v": 1.0}', b'{"v": "1"}', b'{"v": [1]}', b'{"v": false}']
        for body in bodies:
            r = h.cmd("start", body)
            h.step(2)
            if r["ok"] or h.d.state == "RUNNING":
                started += 1
                h.apply("stop")
        row("`start` with body {\"v\": true}, 1.0, \"1\", [1], false (lock-step daemon, pose and nodes healthy)",
            len(bodies), "refused, robot stays IDLE", f"started the robot {started} times; state {h.d.state}")
        ok = h.apply("start", b'{"v": 1}')["ok"] and h.d.state == "RUNNING"
        h.apply("stop")
        row("`start` with body {\"v\": 1} (control)", 1, "accepted, RUNNING", "RUNNING" if ok else "not started")
        sent = []
        for verb in ("start", "stop", "estop", "reset", "trajectory", "status", "config"):
            sent += [(verb, json.dumps({"v": True}).encode()), (verb, json.dumps({"v": 1.0}).encode())]
        sent += [("trajectory", json.dumps({"type": "line", "speed": b}).encode()) for b in (True, False)]
        sent += [("trajectory", json.dumps({"type": "arc", "speed": 0.1, "radius": True}).encode())]
        res = [reply_of(h, v, b) for v, b in sent]
        row("every verb with v = true / 1.0; trajectory speed/radius = bool", len(res),
            "all refused (ok false), one line", tally(res))
        sent = [("fly", b""), ("x" * 5000, b""), ("start\n", b""), ("stop", b'{"v":1,"w":2}'),
                ("stop", json.dumps({f"k{i}" * 50: i for i in range(300)}).encode()),
                ("trajectory", b'{"type":"spiral"}'), ("trajectory", b'{"type":"line"}'),
                ("trajectory", b'{"type":"line","speed":"fast"}'), ("trajectory", b'{"type":"arc","speed":0.1,"radius":0}'),
                ("status", b"\xff\xff"), ("config", b"[1,2]"), ("reset", b'{"v":1,"v":1}')]
        res = [reply_of(h, v, b) for v, b in sent]
        row("unknown verbs (incl. 5000 chars), unknown keys (300 x 100 chars), wrong types, bad JSON", len(res),
            "refused, one line < 300 chars", tally(res))
        arc = {"v": 1, "type": "arc", "speed": 0.1, "radius": 1.0}
        res = []
        for _ in range(n_fuzz):
            verb = rng.choice(["start", "stop", "estop", "reset", "trajectory", "status", "config", "", "Start",
                               "trajectory/x"])
            res.append(reply_of(h, verb, fuzz_json(rng, arc if verb.startswith("traj") else {"v": 1})))
            h.step(1)
            if h.d.state != "IDLE":
                h.apply("stop")
                h.apply("reset")
        row(f"random command requests (verb x mutated body, seed {SEED})", len(res),
            "ok or an error reply, never an exception", tally(res))
    finally:
        h.close()


def reply_of(h, verb, body) -> tuple[str, int]:
    try:
        r = json.loads(h.d.handle_command(verb, body))
    except Exception as e:
        return f"crash:{type(e).__name__}", 0
    if r["ok"]:
        return "ok", 0
    m = r["error"]
    internal = "invalid request:" in m  # the daemon's catch-all for an exception of the validator
    return ("internal" if internal else "error" if "\n" not in m else "multiline"), len(m)


# ------------------------------------------------------------------ build files

def build_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    src = (ROOT / "amrd" / "build" / "builds" / "paper-n8.yaml").read_text()
    base = yaml.safe_load(src)
    files: dict[str, tuple[Path, str]] = {}

    def put(name, data: bytes, what):
        p = tmp / f"{name}.yaml"
        p.write_bytes(data)
        files[name] = (p, what)

    def edit(name, what, fn):
        d = copy.deepcopy(base)
        fn(d)
        put(name, yaml.safe_dump(d).encode(), what)

    put("latin1", ("# café\n" + src).encode("latin-1"), "latin-1 file")
    put("utf16", src.encode("utf-16"), "UTF-16 file")
    put("binary", bytes(range(256)) * 8, "binary file")
    bomb = "l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
        f"l{i + 1}: &l{i + 1} [{', '.join([f'*l{i}'] * 9)}]\n" for i in range(8))
    put("bomb", bomb.encode(), "YAML alias bomb (9 levels of 9)")
    put("dupkey", (src + "\ncontrol:\n  dT: 5.0\n").encode(), "duplicate key (a second `control:`)")
    edit("nodeids", "can.node_ids with 16 (protocol 1..15)", lambda d: d.setdefault("can", {}).update(
        node_ids=list(range(9, 17))))
    edit("lead", "realtime.selection_lead_s = control.dT", lambda d: d.setdefault("realtime", {}).update(
        selection_lead_s=float(d.get("control", {}).get("dT", 1.0))))
    for i, name in enumerate(["", "a/b", "*", "a$b", "a?", "a#b", "a b"]):
        edit(f"robot{i}", f"zenoh.robot = {name!r}", lambda d, name=name: d.setdefault("zenoh", {}).update(robot=name))
    edit("zcf", "zenoh.config_file that does not exist", lambda d: d.setdefault("zenoh", {}).update(
        config_file=str(tmp / "missing.json5")))
    edit("booln", "geometry.n = true", lambda d: d["geometry"].update(n=True))
    edit("floatn", "geometry.n = 8.0", lambda d: d["geometry"].update(n=8.0))
    junk = copy.deepcopy(base)
    for i in range(40):
        junk[f"junk{i}"] = "v" * 5000
    put("junk", yaml.safe_dump(junk).encode(), "40 unknown keys with 5 kB values")
    return files


def run_cli(args, timeout: float = 60.0) -> tuple[int | str, str, float]:
    """(exit status or 'killed at timeout', stderr, seconds); subprocess.run kills the child at the timeout."""
    t0 = time.monotonic()
    try:
        p = subprocess.run([sys.executable, "-m", "amrd.cli.main", *args], capture_output=True, text=True,
                           timeout=timeout, cwd=ROOT, errors="replace")
    except subprocess.TimeoutExpired as e:
        err = e.stderr.decode(errors="replace") if isinstance(e.stderr, bytes) else (e.stderr or "")
        return f"killed after {timeout:g} s", err, time.monotonic() - t0
    return p.returncode, p.stderr, time.monotonic() - t0


def probe_build_cli(tmp: Path) -> None:
    for name, (f, what) in build_files(tmp).items():
        rc_c, err_c, t_c = run_cli(["check-config", str(f)])
        rc_r, err_r, _ = run_cli(["run", "--config", str(f), "--can-interface", "virtual", "--max-seconds", "0.5"])
        tb = "Traceback" in err_c or "Traceback" in err_r
        lines = len(err_c.strip().splitlines())
        row(f"build file: {what}", 2, "check-config and run exit 2, a short error naming what to change",
            f"check-config {rc_c} / run {rc_r}; {lines} line(s), {len(err_c)} B{'; TRACEBACK' if tb else ''}"
            f"{'; ' + str(round(t_c, 1)) + ' s' if t_c > 5 else ''}")


def probe_build_sweeps(rng: random.Random, n_fuzz: int) -> None:
    docs = {n: load_build(n).raw for n in shipped_builds()}
    leaves = []
    for name, d in docs.items():
        for path in paths_of(d):
            v = get(d, path)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                leaves.append((name, path, v))
    res = []
    for name, path, v in leaves:
        for b in (True, False):
            d = copy.deepcopy(docs[name])
            get(d, path[:-1])[path[-1]] = b
            res.append(classify_build(d))
    row("every numeric leaf of the shipped builds set to true / false", len(res), "all refused (ConfigError)",
        tally(res))
    res = []
    from amrd.build.config import SCHEMA

    for name, path, v in leaves:
        if isinstance(v, int) and kind_of(SCHEMA, path) == "int":
            d = copy.deepcopy(docs[name])
            get(d, path[:-1])[path[-1]] = float(v)
            res.append(classify_build(d))
    row("every integer field of the shipped builds written as a float (8 -> 8.0)", len(res), "all refused",
        tally(res))
    texts = [(ROOT / "amrd" / "build" / "builds" / f"{n}.yaml").read_bytes() for n in shipped_builds()]
    res = []
    for _ in range(n_fuzz):
        b = bytearray(rng.choice(texts))
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            chunk = rng.choice([bytes([rng.randrange(256)]), b"&a ", b"*a", b": ", b"\n", b"[", b"{", b"- ",
                                b"true", b"1.0", b"\t", b"\x00", b"!!binary ", b"!!python/object "])
            op = rng.random()
            if op < 0.4:
                b[i:i + len(chunk)] = chunk
            elif op < 0.8:
                b[i:i] = chunk
            else:
                del b[i:i + len(chunk)]
        res.append(classify_bytes(bytes(b), tmp_dir()))
    row(f"random byte mutations of the shipped build files (seed {SEED})", len(res),
        "a build or a ConfigError (lines < 300 chars, at most 11), never another exception", tally(res))


_TMP: list[Path] = []


def tmp_dir() -> Path:
    return _TMP[0]


def classify_bytes(data: bytes, tmp: Path) -> tuple[str, int]:
    f = tmp / "fuzz.yaml"
    f.write_bytes(data)
    try:
        b = load_build(f)
        check_runnable(b, str(f))
        return "ok", 0
    except ConfigError as e:
        return config_verdict(e)
    except Exception as e:
        return f"crash:{type(e).__name__}", 0


def classify_build(d) -> tuple[str, int]:
    try:
        b = parse_build(d)
        check_runnable(b, "doc")
        return "ok", 0
    except ConfigError as e:
        return config_verdict(e)
    except Exception as e:
        return f"crash:{type(e).__name__}", 0


def config_verdict(e: ConfigError) -> tuple[str, int]:
    lines = str(e).split("\n")
    longest = max(len(x) for x in lines)
    return ("error" if longest < MAX_LINE and len(lines) <= 11 else "long-error"), longest


def check_runnable(b, source) -> None:
    try:
        from amrd.cli.check import check_runnable as cr
    except ImportError:  # before the runnable check existed: what check-config did
        from amrd.model.modes import mode_table

        mode_table(b)
        return
    cr(b, source)


def paths_of(d, prefix=()):
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out += [prefix + (k,)] + paths_of(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out += [prefix + (i,)] + paths_of(v, prefix + (i,))
    return out


def get(d, path):
    for k in path:
        d = d[k]
    return d


def kind_of(schema, path) -> str:
    f = schema
    for k in path:
        f = f.item if f.kind == "list" else (f.fields or {}).get(k)
        if f is None:
            return "?"
    return f.kind


SEED = 11


def main(argv=None) -> int:
    global SEED
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzz", type=int, default=2000, help="random probes per fuzz row (default 2000)")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--no-subprocess", action="store_true", help="skip the check-config / run rows")
    a = ap.parse_args(argv)
    SEED = a.seed
    rng = random.Random(a.seed)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="amrd-adversary-") as tmp:
        _TMP.append(Path(tmp))
        probe_payloads(rng, a.fuzz)
        probe_commands(rng, a.fuzz // 4)
        probe_build_sweeps(rng, a.fuzz // 4)
        if not a.no_subprocess:
            probe_build_cli(Path(tmp))
    print("| probe | sent | expected | observed |")
    print("|---|---:|---|---|")
    for sent, n, exp, obs in ROWS:
        print(f"| {sent} | {n} | {exp} | {obs} |")
    total = sum(n for _, n, _, _ in ROWS)
    print(f"\n{total} inputs in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
