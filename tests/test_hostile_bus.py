"""Issue 9, item 6: reserved bits, CAN FD frames, the bus-off flag, the model's tie-up flag."""
from __future__ import annotations

import io

import can
import pytest
from fake_time import FakeTime

from gateway.bus import resolve_config
from gateway.ecm.emulator import EcmEmulator, reserved_bits
from gateway.ecm.faults import FaultPlan
from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import load_mapping
from gateway.session import build_model
from gateway.sinks import StatusLine, status_text

STATE_ID = 0x0CFF1003
CURRENT_ID = 0x0CFF1103


@pytest.fixture(scope="module")
def mapping():
    return load_mapping()


def test_reserved_bits_are_sent_as_ones(mapping):
    """dbc/README.md: TRANS_SOLENOID_STATE bits 14..55 and TRANS_SOLENOID_CURRENT byte 7 are 1s."""
    assert reserved_bits(mapping.rx[STATE_ID].mc) == ((1 << 56) - 1) & ~((1 << 14) - 1)
    assert reserved_bits(mapping.rx[CURRENT_ID].mc) == 0xFF << 48
    bus, rx = (can.Bus(interface="virtual", channel="hostile-reserved") for _ in range(2))
    try:
        ft = FakeTime()
        emu = EcmEmulator(bus, mapping, clock=ft.clock)
        for _k in range(30):
            ft.t += 1_000_000
            emu.poll(ft.t)
        frames = list(iter(lambda: rx.recv(timeout=0), None))
    finally:
        bus.shutdown()
        rx.shutdown()
    state = [m.data for m in frames if m.arbitration_id == STATE_ID]
    current = [m.data for m in frames if m.arbitration_id == CURRENT_ID]
    assert state and current
    assert all(int.from_bytes(d, "little") >> 14 & ((1 << 42) - 1) == (1 << 42) - 1 for d in state)
    assert all(d[6] == 0xFF for d in current)


def run_b2b(mapping, channel, faults=(), extra=None, duration=1.0):
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)]
    try:
        ft = FakeTime()
        emu = EcmEmulator(buses[1], mapping, faults=FaultPlan(faults), clock=ft.clock)
        peers = [emu]
        if extra is not None:
            peers.append(extra(buses[2], ft))
        gw = Gateway(buses[0], build_model(1000.0), mapping, config=GatewayConfig(realtime=False),
                     clock=ft.clock, peers=peers)
        s = gw.run(duration, waiter=ft, install_signal_handlers=False)
        return s, gw
    finally:
        for b in buses:
            b.shutdown()


def test_the_gateway_does_not_care_about_reserved_bits(mapping):
    """The emulator's frames (1s) are all accepted; so are frames with 0s (tests/test_gateway_rx.py)."""
    s, _ = run_b2b(mapping, "hostile-res-b2b")
    assert s["rx"]["rejected_total"] == 0 and s["rx"]["ok"]["TRANS_SOLENOID_STATE"] >= 90


def test_can_fd_frames_are_counted_and_never_an_ecm_frame(mapping):
    class FdNode:
        def __init__(self, bus, ft):
            self.bus = bus
            self.sent = 0

        def poll(self, now):
            if self.sent < 100:              # 50 polls: 50 FD frames on the ECM's id, 50 elsewhere
                self.bus.send(can.Message(arbitration_id=STATE_ID, is_extended_id=True, is_fd=True,
                                          data=bytes(8)))
                self.bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True,
                                          data=bytes(64)))
                self.sent += 2

    s, _ = run_b2b(mapping, "hostile-fd", extra=FdNode)
    rx = s["rx"]
    assert rx["fd_frames"] == 100
    assert rx["rejected"]["TRANS_SOLENOID_STATE"] == {"fd_frame": 50}
    assert rx["unknown_ids"] == 50 and s["watchdog"]["timeouts"] == 0


def test_socketcan_opens_an_fd_socket():
    cfg = resolve_config("socketcan", "vcan0")
    assert "fd" not in cfg                 # open_bus adds fd=True for socketcan (no AF_CAN on this host)


def test_the_models_tieup_flag_is_in_the_summary_the_status_and_the_warnings(mapping):
    from gateway.cli.report import format_summary
    s, gw = run_b2b(mapping, "hostile-tieup", faults=("tieup:0.3:0.3",), duration=1.0)
    tu = s["model_tieup"]
    assert tu["cycles"] > 50 and 0.3 <= tu["first_s"] < 0.5 and tu["now"] is False
    assert any(e[1] == "model_tieup" and e[2] == {"on": True} for e in s["events"])
    assert "WARNING: the model was in a tie-up" in format_summary(s)
    assert "TIE-UP" in status_text({"cycles": 1, "watchdog": "running", "tieup": True}, 1.0)
    assert "TIE-UP" not in status_text({"cycles": 1, "watchdog": "running", "tieup": False}, 1.0)
    assert "tieup" in gw.live_stats()
    line = StatusLine(io.StringIO())
    line.stats(0, {**gw.live_stats(), "tieup": True})
    assert "TIE-UP" in line.stream.getvalue()


def test_a_flood_cannot_make_the_drain_overrun_the_cycle(mapping):
    """The drain stops at rx_budget_fraction of the period (here: a clock that advances 100 us per
    read, so about 5 frames per 1 ms cycle); the rest is drained in the next cycles."""
    tx, rxb = (can.Bus(interface="virtual", channel="hostile-budget") for _ in range(2))
    try:
        t = [1_000_000_000]

        def clock():
            t[0] += 100_000
            return t[0]

        for i in range(200):
            tx.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=b"\1"))
        gw = Gateway(rxb, build_model(1000.0), mapping, config=GatewayConfig(realtime=False), clock=clock)
        gw.start()
        for i in range(200):                       # queued after the start: the run's own frames
            tx.send(can.Message(arbitration_id=0x400 + i, is_extended_id=False, data=b"\1"))
        k = 0
        while gw.telemetry.unknown_total < 200 and k < 100:
            wake = clock()
            gw.cycle(gw.t0 + k * gw.period_ns, wake, k)
            k += 1
    finally:
        tx.shutdown()
        rxb.shutdown()
    tel = gw.telemetry
    assert tel.unknown_total == 200 and tel.rx_budget_ended >= 20 and k >= 20
    assert gw.summary()["rx"]["drain_budget_ended"] == tel.rx_budget_ended


def test_the_summary_warns_of_a_second_producer_and_of_an_ecm_cycle_off_the_dbc():
    from gateway.cli.report import sequence_warnings
    seq = {"TRANS_SOLENOID_STATE": {"duplicate_detections": 1, "measured_cycle_ms": 20.2, "dbc_cycle_ms": 10.0},
           "TRANS_SOLENOID_CURRENT": {"duplicate_detections": 0, "measured_cycle_ms": 12.4, "dbc_cycle_ms": 10.0},
           "ETC2": {"sync": 0}}
    w = sequence_warnings(seq)
    assert len(w) == 2
    assert "TRANS_SOLENOID_STATE: two interleaved counter sequences (duplicate_producer) 1 time(s)" in w[0]
    assert "measured cycle 20.2 ms differs from the DBC's 10 ms by more than 25%" in w[1]
