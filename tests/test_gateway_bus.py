"""gateway.bus: python-can configuration layers and the never-raising sender."""
from __future__ import annotations

import errno

import can
import pytest

from gateway.bus import _MESSAGE_FIELDS, BusConfigError, SafeSender, data_frame, open_bus, pending, resolve_config


@pytest.fixture
def no_can_env(monkeypatch, tmp_path):
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))      # no ~/can.conf
    return monkeypatch


def test_options_override_environment(no_can_env):
    no_can_env.setenv("CAN_INTERFACE", "socketcan")
    no_can_env.setenv("CAN_CHANNEL", "can7")
    assert resolve_config()["interface"] == "socketcan"
    cfg = resolve_config("virtual", "x")
    assert cfg["interface"] == "virtual" and cfg["channel"] == "x"
    cfg = resolve_config(channel="can1")
    assert cfg["interface"] == "socketcan" and cfg["channel"] == "can1"


def test_can_conf_file_layer(no_can_env, tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = fromfile\n")
    cfg = resolve_config()
    assert cfg["interface"] == "virtual" and cfg["channel"] == "fromfile"
    bus = open_bus()
    try:
        assert bus.channel_info
    finally:
        bus.shutdown()


def test_missing_interface_and_refused_interface(no_can_env):
    with pytest.raises(BusConfigError, match="no CAN interface"):
        resolve_config()
    with pytest.raises(BusConfigError, match="not allowed"):
        resolve_config("udp_multicast", "239.0.0.1")


def test_safe_sender_counts_instead_of_raising():
    class Bad:
        def __init__(self):
            self.n = 0

        def send(self, msg, timeout=None):
            self.n += 1
            if self.n % 2:
                raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
            if self.n == 4:
                raise can.CanOperationError("Transmit buffer full")
            if self.n == 6:
                raise OSError(errno.ENETDOWN, "Network is down")
    s = SafeSender(Bad())
    m = can.Message(arbitration_id=1, data=b"")
    results = [s.send(m) for _ in range(8)]
    assert results == [False, True, False, False, False, False, False, True]
    assert s.errors == {"ENOBUFS": 4, "tx_buffer_full": 1, "ENETDOWN": 1}
    assert s.sent == 2 and s.failed == 6


class Queue:
    """recv(timeout=0) from a script: a message, None (empty) or an exception to raise."""

    def __init__(self, script):
        self.script = list(script)
        self.calls = 0

    def recv(self, timeout=None):
        assert timeout == 0
        self.calls += 1
        item = self.script.pop(0) if self.script else None
        if isinstance(item, BaseException):
            raise item
        return item


def test_pending_drains_without_blocking_and_reports_errors():
    m = [can.Message(arbitration_id=i) for i in range(5)]
    q = Queue(m[:3] + [None] + m[3:])
    assert list(pending(q, 100)) == m[:3] and q.calls == 4          # stops at the first empty recv
    q = Queue(m)
    assert list(pending(q, 2)) == m[:2] and q.calls == 2            # at most ``limit``
    errors = []
    q = Queue([m[0], can.CanOperationError("boom"), m[1]])
    assert list(pending(q, 100, errors.append)) == [m[0]]            # an error ends the drain...
    assert [type(e) for e in errors] == [can.CanOperationError]     # ...and is reported, not raised
    q = Queue([OSError("down")])
    assert list(pending(q, 100)) == []                               # no callback: silently ended


@pytest.mark.parametrize("data", [b"\x01\x02\x03\x04\x05\x06\x07\x08", bytearray(b"\xff\x00"), b""])
def test_data_frame_is_the_keyword_constructors_message(data):
    ref = can.Message(timestamp=1704067200.001, arbitration_id=0x18F00503, is_extended_id=True, data=data,
                      check=False)
    msg = data_frame(1704067200.001, 0x18F00503, True, data)
    assert type(msg) is can.Message
    # every field python-can's message has, with the same value and type (the data a bytearray, taken
    # as is when it is one, like the constructor)
    assert set(can.Message.__slots__) - {"__weakref__"} == _MESSAGE_FIELDS
    for f in _MESSAGE_FIELDS:
        assert getattr(msg, f) == getattr(ref, f) and type(getattr(msg, f)) is type(getattr(ref, f)), f
    assert (msg.data is data) == (ref.data is data)
    assert msg.equals(ref) and repr(msg) == repr(ref)
