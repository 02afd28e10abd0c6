"""An MCAP recording (`amrctl record --format mcap`, the HIL's --report MCAP) as recording lines, for
`amrctl plot`: the telemetry documents of the `/amr/telemetry` channel (JSON, as received from
amr/R/state) and the build document of the attachment `build.json`, from the one MCAP reader
(amrd.ctl.recfile.read_mcap, which also reads a file cut short).

    mcap_lines(path) -> [{"key": "amr/R/config", "rx": 0.0, "payload": build}, {"key": "amr/R/state", "rx": s,
                          "payload": telemetry}, ...]

`rx` is the message's log time in seconds; the robot R is the file's `amrd` metadata (amr1 without it).
A file cut short (a recorder killed with SIGKILL) yields the messages of its complete records.
"""
from __future__ import annotations

import json

from amrd.ctl.link import EXIT_ERR, CtlError
from amrd.ctl.recfile import read_mcap
from amrd.extras import require

MAGIC = b"\x89MCAP0\r\n"
TOPIC_TELEMETRY = "/amr/telemetry"  # foxglove_scene.TOPIC_TELEMETRY (tests hold them equal)


def is_mcap(path: str) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _document(data: bytes):
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def mcap_lines(path: str) -> list[dict]:
    """The recording lines of an MCAP file (see the module docstring); CtlError (exit 1) naming the file."""
    require("mcap", "plots", "amrctl plot of an MCAP file")
    try:
        got = read_mcap(path)
    except OSError as e:
        raise CtlError(f"plot: cannot read {path}: {e.strerror}", EXIT_ERR) from None
    robot = got.metadata.get("amrd", {}).get("robot") or "amr1"
    out: list[dict] = []
    build = _document(got.attachments["build.json"]) if "build.json" in got.attachments else None
    if build is not None:
        out.append({"key": f"amr/{robot}/config", "rx": 0.0, "payload": build})
    states = [(t, doc) for topic, t, data in got.messages
              if topic == TOPIC_TELEMETRY and (doc := _document(data)) is not None]
    states.sort(key=lambda x: x[0])  # log time order (stable: the file's order within one time)
    out += [{"key": f"amr/{robot}/state", "rx": t / 1e9, "payload": doc} for t, doc in states]
    return out
