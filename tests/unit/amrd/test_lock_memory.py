"""realtime.lock_memory and lock_memory_pages: which mlockall flags, the build's default and its error, and (in a
process of its own, so this one stays unlocked) what each makes resident: `all` faults in a new mapping at once,
`touched` (MCL_ONFAULT) only the pages used."""
import json
import subprocess
import sys

import pytest

from amrd.build.config import ConfigError, load_build, parse_build
from amrd.runtime import realtime

PROBE = r"""
import json, mmap, sys
from amrd.runtime import realtime

def rss_kb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])

r = realtime._mlockall(True, sys.argv[1])
if not r["applied"]:
    print(json.dumps({"report": r})); sys.exit(0)
before = rss_kb()
m = mmap.mmap(-1, 64 << 20)  # 64 MB, anonymous, not touched
mapped = rss_kb()
for off in range(0, 16 << 20, mmap.PAGESIZE):  # touch the first 16 MB
    m[off] = 1
touched = rss_kb()
print(json.dumps({"report": r, "mapped_kb": mapped - before, "touched_kb": touched - before}))
"""


def test_flags_of_each_choice():
    assert realtime.mlockall_flags("touched") == realtime.MCL_CURRENT | realtime.MCL_FUTURE | realtime.MCL_ONFAULT
    assert realtime.mlockall_flags("all") == realtime.MCL_CURRENT | realtime.MCL_FUTURE
    with pytest.raises(ValueError, match="lock_memory_pages"):
        realtime.mlockall_flags("some")


def test_build_default_and_a_bad_value():
    raw = load_build("paper-n8").raw
    assert parse_build(raw, "x").section("realtime")["lock_memory_pages"] == "touched"
    bad = {**raw, "realtime": {**raw.get("realtime", {}), "lock_memory_pages": "some"}}
    with pytest.raises(ConfigError, match="lock_memory_pages"):
        parse_build(bad, "x")


def test_not_requested_is_not_applied_and_a_bad_choice_is_reported():
    r = realtime._mlockall(False, "all")
    assert r == {"knob": "lock_memory", "requested": False, "applied": False, "detail": "not requested"}
    bad = realtime._mlockall(True, "some")  # never raises: apply() reports every knob
    assert not bad["applied"] and "lock_memory_pages" in bad["detail"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mlockall and /proc are Linux's")
@pytest.mark.parametrize("pages", ["all", "touched"])
def test_what_each_choice_makes_resident(pages):
    out = subprocess.run([sys.executable, "-c", PROBE, pages], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    if not got["report"]["applied"]:
        pytest.skip(f"mlockall not permitted here: {got['report']['detail']}")
    assert ("MCL_ONFAULT" in got["report"]["detail"]) == (pages == "touched")
    if pages == "all":  # the new mapping resident at once
        assert got["mapped_kb"] >= 60 << 10, got
    else:  # only what was used
        assert got["mapped_kb"] < 8 << 10 and 15 << 10 <= got["touched_kb"] < 40 << 10, got
