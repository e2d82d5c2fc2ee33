"""Smoke tests on a real SocketCAN vcan interface (never a mock).

They skip when vcan0 is not there. On a host without CAN support run them inside the QEMU VM::

    scripts/vcan-vm.sh -- "$VENV/bin/python" -m pytest -m vcan tests/test_vcan_smoke.py -q

(see docs/vcan-vm.md). Each test uses its own arbitration IDs and a receive filter, so other
traffic on vcan0 does not disturb it.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

CHANNEL = "vcan0"
RECV_TIMEOUT = 5.0  # generous: the emulated CPU in the VM is 10-20x slower

pytestmark = pytest.mark.vcan


def _iface_attr(name: str, attr: str) -> str | None:
    try:
        return (Path("/sys/class/net") / name / attr).read_text().strip()
    except OSError:
        return None


def _vcan_skip_reason(name: str = CHANNEL) -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python/platform has no AF_CAN sockets"
    if _iface_attr(name, "type") is None:
        return (
            f"{name} not present (no SocketCAN here: run via scripts/vcan-vm.sh, "
            f"or `sudo modprobe vcan; sudo ip link add dev {name} type vcan; "
            f"sudo ip link set {name} mtu 72 up`)"
        )
    if _iface_attr(name, "type") != "280":
        return f"{name} is not a CAN interface"
    flags = _iface_attr(name, "flags")
    if flags is None or not int(flags, 16) & 0x1:
        return f"{name} is down (`sudo ip link set {name} up`)"
    return None


@pytest.fixture(scope="module")
def vcan0() -> str:
    reason = _vcan_skip_reason()
    if reason:
        pytest.skip(reason)
    return CHANNEL


@pytest.fixture
def fd_vcan0(vcan0: str) -> str:
    mtu = _iface_attr(vcan0, "mtu")
    if mtu != "72":
        pytest.skip(f"{vcan0} has mtu {mtu}, CAN FD needs 72 (`sudo ip link set {vcan0} mtu 72`)")
    return vcan0


def _open_pair(channel: str, can_id: int, *, extended: bool = False, fd: bool = False):
    mask = 0x1FFFFFFF if extended else 0x7FF
    tx = can.Bus(interface="socketcan", channel=channel, fd=fd)
    rx = can.Bus(
        interface="socketcan",
        channel=channel,
        fd=fd,
        can_filters=[{"can_id": can_id, "can_mask": mask, "extended": extended}],
    )
    return tx, rx


def _round_trip(channel: str, sent: can.Message, *, fd: bool = False):
    """``sent`` from one bus on ``channel``, what a second bus filtered on its ID receives (None: nothing)."""
    tx, rx = _open_pair(channel, sent.arbitration_id, extended=sent.is_extended_id, fd=fd)
    try:
        tx.send(sent, timeout=RECV_TIMEOUT)
        return rx.recv(timeout=RECV_TIMEOUT)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_classic_frame_round_trip(vcan0: str) -> None:
    sent = can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes([0xDE, 0xAD, 0xBE, 0xEF, 1, 2, 3, 4]))
    got = _round_trip(vcan0, sent)
    assert got is not None, "frame not received"
    assert got.arbitration_id == 0x123
    assert not got.is_extended_id
    assert not got.is_fd
    assert not got.is_remote_frame
    assert not got.is_error_frame
    assert got.dlc == 8
    assert bytes(got.data) == bytes([0xDE, 0xAD, 0xBE, 0xEF, 1, 2, 3, 4])
    assert got.channel == vcan0
    assert got.timestamp > 0


def test_extended_id_frame_round_trip(vcan0: str) -> None:
    got = _round_trip(vcan0, can.Message(arbitration_id=0x18DAF110, is_extended_id=True, data=b"\x02\x10\x03"))
    assert got is not None, "frame not received"
    assert got.arbitration_id == 0x18DAF110
    assert got.is_extended_id
    assert got.dlc == 3
    assert bytes(got.data) == b"\x02\x10\x03"


def test_can_fd_frame_round_trip(fd_vcan0: str) -> None:
    payload = bytes(range(64))
    sent = can.Message(arbitration_id=0x321, is_extended_id=False, is_fd=True, bitrate_switch=True,
                       error_state_indicator=True, data=payload)
    got = _round_trip(fd_vcan0, sent, fd=True)
    assert got is not None, "CAN FD frame not received"
    assert got.arbitration_id == 0x321
    assert got.is_fd
    assert got.bitrate_switch
    assert got.error_state_indicator
    assert got.dlc == 64
    assert bytes(got.data) == payload


def test_can_fd_odd_length_is_padded_to_dlc(fd_vcan0: str) -> None:
    # 13 data bytes are not a valid FD length: the kernel pads to the next DLC (16).
    got = _round_trip(fd_vcan0, can.Message(arbitration_id=0x322, is_extended_id=False, is_fd=True, data=b"\xAA" * 13),
                      fd=True)
    assert got is not None
    assert got.is_fd
    assert not got.bitrate_switch
    assert got.dlc == 16
    assert bytes(got.data[:13]) == b"\xAA" * 13


def test_1000_frames_all_received_in_order(vcan0: str) -> None:
    n = 1000
    can_id = 0x2A0
    tx, rx = _open_pair(vcan0, can_id)
    received: list = []
    done = threading.Event()

    def reader() -> None:
        deadline = time.monotonic() + 60.0
        while len(received) < n and time.monotonic() < deadline:
            msg = rx.recv(timeout=RECV_TIMEOUT)
            if msg is None:
                break
            received.append(msg)
        done.set()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    try:
        for i in range(n):
            tx.send(
                can.Message(arbitration_id=can_id, is_extended_id=False, data=i.to_bytes(4, "big") + b"\x55\xAA"),
                timeout=RECV_TIMEOUT,
            )
        assert done.wait(90.0), "reader did not finish"
    finally:
        tx.shutdown()
        thread.join(10.0)
        rx.shutdown()

    assert len(received) == n, f"received {len(received)} of {n} frames"
    seq = [int.from_bytes(bytes(m.data[:4]), "big") for m in received]
    assert seq == list(range(n)), "frames lost or out of order"
    assert all(m.arbitration_id == can_id and m.dlc == 6 and bytes(m.data[4:]) == b"\x55\xAA" for m in received)
    stamps = [m.timestamp for m in received]
    assert stamps == sorted(stamps)
