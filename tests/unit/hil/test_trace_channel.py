"""A CAN trace of the HIL's daemon names its frames by the build's channel (can0), not by the in-process virtual
channel its bus is on (amr-hil-<random>), as docs/hil.md and --can-trace say."""
import can

from amrd.io.can.trace import CanTrace


def test_trace_of_a_virtual_bus_names_the_configured_channel():
    bus = can.Bus(interface="virtual", channel="amr-hil-0123abcd")
    try:
        tr = CanTrace(None, "can0")
        tr.attach(bus, "can0")
        assert tr.channel == "can0" and tr.rename
        m = can.Message(arbitration_id=0x701, data=bytes(8), channel="amr-hil-0123abcd")
        seen = []
        tr.logger = type("L", (), {"on_message_received": lambda self, x: seen.append(x.channel)})()
        tr.received(m)
        assert seen == ["can0"]
    finally:
        bus.shutdown()
