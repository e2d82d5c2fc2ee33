"""The ``canest_loopback`` python-can interface: virtual-bus semantics, opened through python-can's
entry point, and a receive side that ``poll`` can wait on without losing a wake-up."""
import select
import threading
import time

import can
import pytest


@pytest.fixture
def pair():
    a = can.Bus(interface="canest_loopback", channel="test-pair")
    b = can.Bus(interface="canest_loopback", channel="test-pair")
    yield a, b
    a.shutdown()
    b.shutdown()


def test_opened_through_python_cans_interface_table(pair):
    a, b = pair
    assert "canest_loopback" in can.interfaces.VALID_INTERFACES
    a.send(can.Message(arbitration_id=0x18DAF110, is_extended_id=True, data=b"\x01\x02\x03"))
    m = b.recv(timeout=1.0)
    assert (m.arbitration_id, m.is_extended_id, bytes(m.data), m.is_rx) == (0x18DAF110, True, b"\x01\x02\x03", True)
    assert a.recv(timeout=0) is None            # its own frame only with receive_own_messages


def test_fileno_is_readable_exactly_while_frames_wait(pair):
    a, b = pair
    assert select.select([b.fileno()], [], [], 0)[0] == []
    a.send(can.Message(arbitration_id=1, data=b"\x00"))
    assert select.select([b.fileno()], [], [], 1.0)[0] == [b.fileno()]
    assert b.recv(timeout=0).arbitration_id == 1
    assert b.recv(timeout=0) is None
    assert select.select([b.fileno()], [], [], 0)[0] == []


def test_recv_waits_for_its_timeout_and_wakes_on_a_frame(pair):
    a, b = pair
    t0 = time.monotonic()
    assert b.recv(timeout=0.2) is None
    assert 0.18 <= time.monotonic() - t0 < 1.0
    threading.Timer(0.1, lambda: a.send(can.Message(arbitration_id=7, data=b""))).start()
    t0 = time.monotonic()
    assert b.recv(timeout=5.0).arbitration_id == 7
    assert time.monotonic() - t0 < 1.0


def test_a_bounded_queue_drops_the_oldest_and_counts_them():
    a = can.Bus(interface="canest_loopback", channel="test-bounded")
    b = can.Bus(interface="canest_loopback", channel="test-bounded", rx_queue_size=10)
    try:
        for i in range(25):
            a.send(can.Message(arbitration_id=i, data=b""))
        got = []
        while (m := b.recv(timeout=0)) is not None:
            got.append(m.arbitration_id)
        assert got == list(range(15, 25)) and b.dropped == 15
    finally:
        a.shutdown()
        b.shutdown()


def test_a_poll_reader_gets_every_frame_in_order_from_a_racing_sender(pair):
    """The reader sleeps in poll() and reads with recv(0) until None, as the daemon's frame path
    does; the sender runs on another thread. A lost wake-up would leave frames waiting (the reader
    gives up after 2 s without a wake-up)."""
    a, b = pair
    n = 30_000
    sender = threading.Thread(target=lambda: [a.send(can.Message(arbitration_id=i & 0x7FF,
                                                                 data=i.to_bytes(4, "little")))
                                              for i in range(n)])
    poller = select.poll()
    poller.register(b.fileno(), select.POLLIN)
    got = []
    sender.start()
    while len(got) < n:
        if not poller.poll(2000):
            break
        while (m := b.recv(timeout=0)) is not None:
            got.append(int.from_bytes(m.data, "little"))
    sender.join()
    assert got == list(range(n))


def test_preserve_timestamps_and_receive_own_messages():
    a = can.Bus(interface="canest_loopback", channel="test-own", receive_own_messages=True,
                preserve_timestamps=True)
    try:
        a.send(can.Message(timestamp=123.5, arbitration_id=5, data=b"\x05"))
        m = a.recv(timeout=1.0)
        assert m.timestamp == 123.5 and m.is_rx is False
    finally:
        a.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=5, data=b""))
