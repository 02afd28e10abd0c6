"""The DBC records the codecs compile their layouts from: the packaged table equals a fresh cantools parse of
the DBC it was made from, an edited DBC is parsed (never read from a stale table), and importing the protocol
parses no DBC (cantools is not even imported)."""
import subprocess
import sys

import pytest

from firmware_protocol import dbc_records
from firmware_protocol.dbc_tables import TABLES

REMAKE = "the table is stale: run `python -m firmware_protocol.dbc_records`"


@pytest.mark.parametrize("name", ["amr.dbc", "amr_fd.dbc"])
def test_the_table_is_the_packaged_dbc_parsed(name):
    text = dbc_records.packaged_texts()[name]
    assert TABLES[name][0] == dbc_records.digest(text), REMAKE
    assert dbc_records.records(name, text) == dbc_records.parse(text), REMAKE


def test_an_edited_dbc_is_parsed_not_read_from_the_table():
    text = dbc_records.packaged_texts()["amr.dbc"]
    edited = text.replace('BO_ 16 Sync: 2 Host', 'BO_ 16 Sync: 3 Host')
    assert edited != text
    recs = dbc_records.records("amr.dbc", edited)
    assert recs.message("Sync").length == 3  # the edit, not the table's 2
    assert recs == dbc_records.parse(edited)


def test_importing_the_protocol_parses_no_dbc():
    code = ("import sys, firmware_protocol as fp; fp.encode(fp.Sync(1)); fp.codec_fd.FEEDBACK_BASE; "
            "print('cantools' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
