"""The telemetry's `seq` numbers the documents the publisher built and handed to the link: a snapshot the
publisher's thread replaced before taking it (coalesced under load) takes no number and is counted apart,
so a gap on a subscriber is a document lost after the daemon published it (the soak's lost telemetry)."""
import collections

from amrd.runtime import publisher as pub_mod
from amrd.runtime.publisher import TelemetryPublisher


class Net:
    def __init__(self, fail_at=()):
        self.docs, self.fail_at = [], set(fail_at)

    def publish_state(self, doc):
        if doc["seq"] in self.fail_at:
            raise RuntimeError("put failed")
        self.docs.append(doc)


def _publisher(monkeypatch, net):
    monkeypatch.setattr(pub_mod.tm, "ring_stats", lambda snap: {})
    monkeypatch.setattr(pub_mod.tm, "telemetry_doc", lambda snap, now, seq, rings: {"seq": seq, "snap": snap,
                                                                                     "timing": {}})
    return TelemetryPublisher(net, collections.Counter(), split=None)


def test_coalesced_snapshots_take_no_seq_and_are_counted(monkeypatch):
    net = Net()
    p = _publisher(monkeypatch, net)
    p._thread = object()  # threaded: hand() only fills the slot, the thread's _flush() publishes
    for snap in ("a", "b", "c"):  # the thread late: a and b are replaced before it takes one
        p.hand(snap, 0.0)
    p._flush()
    p.hand("d", 0.1)
    p._flush()
    assert [(d["seq"], d["snap"]) for d in net.docs] == [(1, "c"), (2, "d")]
    assert p.counters["telemetry_coalesced"] == 2 and p.dropped == 2


def test_unthreaded_publisher_numbers_every_tick_and_a_failed_put_keeps_its_number(monkeypatch):
    net = Net(fail_at={2})
    p = _publisher(monkeypatch, net)
    for i in range(4):
        p.hand(i, float(i))
    assert [d["seq"] for d in net.docs] == [1, 3, 4]  # the failed one is counted, not renumbered
    assert p.counters["telemetry_errors"] == 1 and p.counters["telemetry_coalesced"] == 0
