"""Frames queued before the loop starts are not fed to the model (they are discarded and counted);
error frames queued before the start are still counted."""
from __future__ import annotations

import can

from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import load_mapping
from gateway.session import build_model as make_model


def test_backlog_from_before_the_start_is_discarded_not_processed():
    mapping = load_mapping()
    bus = can.Bus(interface="virtual", channel="start-backlog")
    aux = can.Bus(interface="virtual", channel="start-backlog")
    try:
        sol = mapping.codec.by_name["TRANS_SOLENOID_STATE"]
        for _ in range(50):   # a stale backlog under the ECM's identifier (content irrelevant: never read)
            aux.send(can.Message(arbitration_id=sol.frame_id, is_extended_id=True, data=bytes(8)))
        aux.send(can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8)))     # bus-off
        gw = Gateway(bus, make_model(1000.0), mapping, config=GatewayConfig(realtime=False))
        s = gw.run(0.05, install_signal_handlers=False)
    finally:
        bus.shutdown()
        aux.shutdown()
    assert s["rx"]["stale_discarded_at_start"] == 50
    assert s["rx"]["rejected_total"] == 0 and sum(s["rx"]["ok"].values()) == 0
    assert s["rx"]["error_frames"] == 1 and s["rx"]["bus_off_frames"] == 1


class _Flooder:
    """A peer that puts ``n`` ETC2 frames on the bus after every cycle (more than the loop reads)."""

    def __init__(self, bus: can.BusABC, frame_id: int, n: int):
        self.bus, self.frame_id, self.n, self.sent = bus, frame_id, n, 0

    def poll(self, now: int) -> None:
        for _ in range(self.n):
            self.bus.send(can.Message(arbitration_id=self.frame_id, is_extended_id=True, data=bytes(8)))
            self.sent += 1


def test_frames_left_in_the_socket_when_the_loop_ends_are_received_not_lost():
    """A drain bounded per cycle (``max_rx_per_cycle``, the time budget) leaves a backlog that the last
    cycle does not read; those frames arrived while the loop ran and are received after it (counted,
    recorded), not left unread and unaccounted (seen in the vcan suite on a busy host: ~0.9 s of ECM
    frames the gateway never accounted for)."""
    mapping = load_mapping()
    bus = can.Bus(interface="virtual", channel="stop-backlog")
    aux = can.Bus(interface="virtual", channel="stop-backlog")
    etc2 = mapping.codec.by_name["ETC2"]
    flood = _Flooder(aux, etc2.frame_id, 3)
    try:
        gw = Gateway(bus, make_model(200.0), mapping, peers=[flood],
                     config=GatewayConfig(rate_hz=200.0, realtime=False, max_rx_per_cycle=1, j1939=False))
        s = gw.run(0.1, install_signal_handlers=False)
        late = can.Message(arbitration_id=etc2.frame_id, is_extended_id=True, data=bytes(8))
        aux.send(late)                     # after the run: not the run's
        assert bus.recv(timeout=0) is not None     # still there: the gateway's final drain had ended
    finally:
        bus.shutdown()
        aux.shutdown()
    rx = s["rx"]
    got = rx["ok"]["ETC2"] + sum(rx["rejected"]["ETC2"].values())
    assert got == flood.sent == rx["frames"]
    assert rx["drained_at_stop"] == flood.sent - (s["cycles"] - 1) > 0     # the first cycle read none
    assert rx["socket_drops"] is None         # a virtual bus has no kernel socket to ask
