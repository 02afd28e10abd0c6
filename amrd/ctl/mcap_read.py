"""An MCAP recording (`amrctl record --format mcap`, the HIL's --report MCAP) read back as recording lines,
for `amrctl plot`: the telemetry documents of the `/amr/telemetry` channel (JSON, as received from
amr/R/state) and the build document of the attachment `build.json`.

    read_mcap(path) -> [{"key": "amr/R/config", "rx": 0.0, "payload": build}, {"key": "amr/R/state", "rx": s,
                         "payload": telemetry}, ...]

`rx` is the message's log time in seconds. A file cut short (a recorder killed with SIGKILL) yields the
messages of its complete chunks.
"""
from __future__ import annotations

import json

from amrd.ctl.link import EXIT_ERR, CtlError
from amrd.extras import require

MAGIC = b"\x89MCAP0\r\n"
TOPIC_TELEMETRY = "/amr/telemetry"  # foxglove_scene.TOPIC_TELEMETRY (tests hold them equal)


def is_mcap(path: str) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _telemetry(messages, robot: str, out: list) -> list:
    """Append the JSON telemetry documents of (schema, channel, message) triples to `out` as state lines."""
    for _schema, channel, msg in messages:
        if channel.message_encoding != "json":
            continue
        try:
            doc = json.loads(msg.data)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(doc, dict):
            out.append({"key": f"amr/{robot}/state", "rx": msg.log_time / 1e9, "payload": doc})
    return out


def _build_line(reader, robot: str) -> list:
    for att in reader.iter_attachments():
        if att.name == "build.json":
            return [{"key": f"amr/{robot}/config", "rx": 0.0, "payload": json.loads(att.data)}]
    return []


def read_mcap(path: str) -> list[dict]:
    """The recording lines of an MCAP file (see the module docstring); CtlError (exit 1) naming the file."""

    require("mcap", "plots", "amrctl plot of an MCAP file")
    from mcap.reader import NonSeekingReader, make_reader

    try:
        with open(path, "rb") as f:
            try:  # with its summary: metadata (the robot), the build attachment, the indexed messages
                reader = make_reader(f)
                meta = {m.name: m.metadata for m in reader.iter_metadata()}
                robot = meta.get("amrd", {}).get("robot") or "amr1"
                return _telemetry(reader.iter_messages(topics=[TOPIC_TELEMETRY]), robot, _build_line(reader, robot))
            except Exception:  # no summary (file cut short): front to back, what comes before the torn end
                f.seek(0)
                out: list = []
                try:
                    messages = NonSeekingReader(f).iter_messages(topics=[TOPIC_TELEMETRY], log_time_order=False)
                    _telemetry(messages, "amr1", out)
                except Exception:
                    pass
                return out
    except OSError as e:
        raise CtlError(f"plot: cannot read {path}: {e.strerror}", EXIT_ERR) from None
