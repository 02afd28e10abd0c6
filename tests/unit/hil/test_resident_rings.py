"""The HIL's timing rings are resident from the start: filling them over a soak does not grow the process."""
import subprocess
import sys

from hil.world.rings import resident_ring

SIZE = 65536  # 512 kB of samples, the nodes' Sync-interval ring

# In a fresh interpreter (the allocator's state of a test session, glibc's raised mmap threshold after a
# large free, would hide the lazily mapped pages): the anonymous memory a fill of 65536 samples adds to a
# plain Ring and to a resident one, both kept alive.
FILL = f"""
from amrd.runtime.loop import Ring
from hil.procs.child import memory_kb
from hil.world.rings import resident_ring

def growth(ring):
    before = memory_kb()["anon"]
    for _ in range({SIZE}):
        ring.add(1e-3)
    return memory_kb()["anon"] - before

plain = Ring({SIZE})
resident = resident_ring({SIZE})
print(growth(plain), growth(resident))
"""


def test_a_resident_ring_is_empty():
    r = resident_ring(16)
    assert len(r) == 0 and r.stats()["n"] == 0 and r.max_all == 0.0
    r.add(2e-3)
    assert len(r) == 1 and r.stats(1e3)["p50"] == 2.0


def test_filling_a_resident_ring_does_not_grow_the_process_as_a_plain_one_does():
    out = subprocess.run([sys.executable, "-c", FILL], capture_output=True, text=True, timeout=30, check=True)
    plain_kb, resident_kb = (int(x) for x in out.stdout.split())
    assert plain_kb > 256  # the soak's figure: a plain ring's pages come in as its samples are written
    assert resident_kb < 64
