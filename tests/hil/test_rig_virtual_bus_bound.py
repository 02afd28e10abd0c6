"""The in-process rig's virtual bus: a nodes' side that does not read (a starved thread) makes the daemon's
sends fail once its receive queue is full, instead of keeping every frame in the daemon's process."""
import can


def test_the_nodes_receive_queue_is_bounded_and_a_full_one_fails_the_send():
    from hil.run.rig import NODES_RX_QUEUE, open_buses

    daemon, nodes = open_buses("virtual")
    try:
        failed = 0
        for i in range(NODES_RX_QUEUE + 50):
            try:
                daemon.send(can.Message(arbitration_id=0x80, data=bytes([i % 256])), timeout=0.0)
            except can.CanError:
                failed += 1
        assert failed == 50  # the 50 past the bound, each a failed send the daemon counts
        assert nodes.recv(timeout=0.0).data == bytes([0])  # what was queued is delivered, oldest first
        daemon.send(can.Message(arbitration_id=0x80, data=b"\x01"), timeout=0.0)  # room again: sent
        nodes.send(can.Message(arbitration_id=0x181, data=b"\x02"), timeout=0.0)  # the other way: unbounded
        assert daemon.recv(timeout=0.1).arbitration_id == 0x181
    finally:
        daemon.shutdown()
        nodes.shutdown()
