"""The one MCAP reader (amrd.ctl.recfile.read_mcap) and the recording lines `amrctl plot` builds on it
(amrd.ctl.mcap_read.mcap_lines): a whole file with its metadata and build attachment, a file cut at
every byte (a killed recorder) read up to its last whole record and never an error."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("mcap")
from mcap.writer import Writer  # noqa: E402

from amrd.ctl.link import CtlError  # noqa: E402
from amrd.ctl.mcap_read import TOPIC_TELEMETRY, is_mcap, mcap_lines  # noqa: E402
from amrd.ctl.recfile import read_mcap  # noqa: E402

BUILD = {"name": "paper-n8", "geometry": {"n": 8}}


def write_mcap(path, n=40, robot="amr7", chunk_size=256):
    """n telemetry documents (seq 0..n-1, 20 ms apart) plus one non-JSON message on the same topic."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start()
        w.add_metadata("amrd", {"robot": robot})
        w.add_attachment(create_time=0, log_time=0, name="build.json", media_type="application/json",
                         data=json.dumps(BUILD).encode())
        ch = w.register_channel(TOPIC_TELEMETRY, "json", 0)
        other = w.register_channel("/amr/other", "json", 0)
        for i in range(n):
            t = 1_000_000_000 + i * 20_000_000
            w.add_message(ch, log_time=t, data=json.dumps({"seq": i}).encode(), publish_time=t)
            w.add_message(other, log_time=t, data=b"{}", publish_time=t)
        w.add_message(ch, log_time=t, data=b"\xff not json", publish_time=t)
        w.finish()
    return path


def test_a_whole_file_its_messages_metadata_and_attachment(tmp_path):
    got = read_mcap(str(write_mcap(tmp_path / "a.mcap")))
    assert got.why is None
    tele = [(t, d) for topic, t, d in got.messages if topic == TOPIC_TELEMETRY]
    assert len(tele) == 41 and [json.loads(d)["seq"] for _, d in tele[:40]] == list(range(40))
    assert sum(1 for topic, *_ in got.messages if topic == "/amr/other") == 40
    assert got.metadata == {"amrd": {"robot": "amr7"}}
    assert json.loads(got.attachments["build.json"]) == BUILD


def test_recording_lines_name_the_robot_and_skip_what_is_not_a_document(tmp_path):
    path = write_mcap(tmp_path / "a.mcap")
    assert is_mcap(str(path)) and not is_mcap(str(tmp_path / "absent"))
    lines = mcap_lines(str(path))
    assert lines[0] == {"key": "amr/amr7/config", "rx": 0.0, "payload": BUILD}
    states = lines[1:]
    assert [x["key"] for x in states] == ["amr/amr7/state"] * 40  # the non-JSON message is skipped
    assert [x["payload"]["seq"] for x in states] == list(range(40))
    assert states[1]["rx"] == pytest.approx(1.02)


def test_a_cut_file_reads_up_to_its_last_whole_record_at_every_length(tmp_path):
    data = write_mcap(tmp_path / "a.mcap").read_bytes()
    whole = [json.loads(d)["seq"] for topic, _, d in read_mcap(str(tmp_path / "a.mcap")).messages
             if topic == TOPIC_TELEMETRY and d.startswith(b"{")]
    cut = tmp_path / "cut.mcap"
    counts = []
    for k in sorted({*range(0, len(data), max(1, len(data) // 200)), len(data) - 1}):  # ~200 cuts, the last byte too
        cut.write_bytes(data[:k])
        got = read_mcap(str(cut))  # never raises
        assert got.why is not None
        seqs = [json.loads(d)["seq"] for topic, _, d in got.messages if topic == TOPIC_TELEMETRY and d.startswith(b"{")]
        assert seqs == whole[:len(seqs)] and len(seqs) >= (counts[-1] if counts else 0)  # longer never reads less
        counts.append(len(seqs))
    assert counts[0] == 0 and counts[-1] == 40  # a cut in the summary loses no message
    half = len(data) // 2
    cut.write_bytes(data[:half])
    lines = mcap_lines(str(cut))
    assert lines[0]["key"] == "amr/amr7/config"  # the attachment came before the cut
    seqs = [x["payload"]["seq"] for x in lines[1:]]
    assert 0 < len(seqs) < 40 and seqs == whole[:len(seqs)]  # the chunks before the cut, not the torn one


def test_an_unreadable_file_is_one_line_naming_it(tmp_path):
    with pytest.raises(CtlError, match="cannot read .*absent.mcap") as e:
        mcap_lines(str(tmp_path / "absent.mcap"))
    assert e.value.code == 1 and "\n" not in str(e.value)
