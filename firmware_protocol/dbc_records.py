"""A packaged DBC as plain records: what the codecs compile their layouts from, without parsing a DBC at import.

    recs = records("amr.dbc", text)   # DbcRecords(attributes, messages); recs.message("EStop").cycle_time

`records` takes them from `dbc_tables.TABLES` when `text`'s SHA-256 is the one the table was made from, and else
parses `text` with cantools (the same records; a process pays cantools' import and the parse, ~0.3 s on this
project's 2-core machine): an edited DBC is never read from a stale table. `from_database(db)` is the one function
that turns a cantools database into records; `python -m firmware_protocol.dbc_records` rewrites dbc_tables.py
with it, and the protocol's tests fail while the table differs from the DBC it names.
"""
from __future__ import annotations

import hashlib
import pathlib
import pprint
import sys
from typing import NamedTuple

__all__ = ["DbcRecords", "MessageRecord", "SignalRecord", "from_database", "parse", "records", "write_tables"]


class SignalRecord(NamedTuple):
    name: str
    start: int
    length: int
    byte_order: str
    is_float: bool
    is_signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    identity: bool  # scale 1, offset 0, integer: cantools' IdentityConversion


class MessageRecord(NamedTuple):
    name: str
    frame_id: int
    is_extended: bool
    is_fd: bool
    multiplexed: bool
    length: int
    cycle_time: int | None  # [ms]
    signals: tuple[SignalRecord, ...]


class DbcRecords(NamedTuple):
    attributes: dict  # DBC attribute name -> value
    messages: tuple[MessageRecord, ...]

    def message(self, name: str) -> MessageRecord:
        for m in self.messages:
            if m.name == name:
                return m
        raise KeyError(name)


def digest(text: str) -> str:
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def from_database(db) -> DbcRecords:
    """A cantools database -> its records (attributes, messages in the database's order)."""
    attrs = {name: a.value for name, a in db.dbc.attributes.items()}
    msgs = []
    for m in db.messages:
        sigs = tuple(SignalRecord(s.name, s.start, s.length, s.byte_order, bool(s.conversion.is_float),
                                  bool(s.is_signed), s.scale, s.offset, s.minimum, s.maximum,
                                  type(s.conversion).__name__ == "IdentityConversion") for s in m.signals)
        msgs.append(MessageRecord(m.name, m.frame_id, bool(m.is_extended_frame), bool(m.is_fd),
                                  bool(m.is_multiplexed()), m.length, m.cycle_time, sigs))
    return DbcRecords(attrs, tuple(msgs))


def parse(text: str) -> DbcRecords:
    """`text` parsed by cantools (strict), as records."""
    import cantools

    return from_database(cantools.database.load_string(text, database_format="dbc", strict=True))


def _from_table(row) -> DbcRecords:
    attrs, msgs = row
    return DbcRecords(dict(attrs), tuple(MessageRecord(*m[:7], tuple(SignalRecord(*s) for s in m[7]))
                                         for m in msgs))


def records(dbc_name: str, text: str) -> DbcRecords:
    """The records of the packaged DBC `dbc_name` whose text is `text`: from the table made from that very
    text, else parsed."""
    try:
        from .dbc_tables import TABLES
    except ImportError:  # not made yet (python -m firmware_protocol.dbc_records makes it)
        TABLES = {}
    row = TABLES.get(dbc_name)
    if row is not None and row[0] == digest(text):
        return _from_table(row[1:])
    return parse(text)


def write_tables(path: pathlib.Path, texts: dict[str, str]) -> str:
    """dbc_tables.py's source for `texts` (DBC name -> text), written to `path`; returns the source."""
    lines = ['"""Every packaged DBC as records (firmware_protocol.dbc_records), made by `python -m',
             'firmware_protocol.dbc_records` from the DBC whose SHA-256 each row names: do not edit."""', "",
             "TABLES = {"]
    for name, text in sorted(texts.items()):
        r = parse(text)
        msgs = tuple(tuple(m[:7]) + (tuple(tuple(s) for s in m.signals),) for m in r.messages)
        row = (digest(text), tuple(sorted(r.attributes.items())), msgs)
        lines.append(f"    {name!r}: " + pprint.pformat(row, width=116, compact=True).replace("\n", "\n    ") + ",")
    lines.append("}")
    src = "\n".join(lines) + "\n"
    path.write_text(src, encoding="ascii")
    return src


def packaged_texts() -> dict[str, str]:
    from importlib import resources

    here = resources.files(__package__)
    return {name: here.joinpath(name).read_text(encoding="ascii") for name in ("amr.dbc", "amr_fd.dbc")}


if __name__ == "__main__":
    out = pathlib.Path(__file__).with_name("dbc_tables.py")
    write_tables(out, packaged_texts())
    print(f"wrote {out.name} from {', '.join(sorted(packaged_texts()))}", file=sys.stderr)
