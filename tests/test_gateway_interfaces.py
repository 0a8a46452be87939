"""gateway.interfaces: the implementations satisfy their protocols; the loop probes no collaborator."""
from __future__ import annotations

import sys

import can
import pytest
from fake_time import FakeTime

import powertrain
from gateway import rt
from gateway.cli.demo import build_scenario
from gateway.ecm import EcmEmulator
from gateway.interfaces import ModelLike, NullRecorder, OperatorSource, Peer, RecordSink, Waiter
from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import load_mapping
from gateway.recording import Recorder, RecorderConfig
from gateway.scenario_input import ScenarioOperator


@pytest.fixture(scope="module")
def mapping():
    return load_mapping()


def test_the_implementations_satisfy_their_protocols(mapping, tmp_path):
    assert isinstance(powertrain.Model(powertrain.load_params(), dt_s=0.001), ModelLike)
    assert isinstance(ScenarioOperator(build_scenario("shift_reversal", 0.1)), OperatorSource)
    bus = can.Bus(interface="virtual", channel="ifaces")
    try:
        assert isinstance(EcmEmulator(bus, mapping), Peer)
    finally:
        bus.shutdown()
    assert isinstance(rt.Waiter("sleep", 0), Waiter)
    assert isinstance(NullRecorder(), RecordSink) and NullRecorder().shares_gil is False
    rec = Recorder(tmp_path / "r.mcap", RecorderConfig(writer="thread"))
    try:
        assert isinstance(rec, RecordSink) and rec.shares_gil is True
    finally:
        rec.close()


class StrictSink:
    """Exactly the RecordSink protocol and nothing else (no ``writer``, no ``__dict__``)."""

    __slots__ = ("shares_gil", "calls")
    failed = False

    def __init__(self, shares_gil):
        self.shares_gil = shares_gil
        self.calls: dict[str, int] = {}

    def _count(self, name):
        self.calls[name] = self.calls.get(name, 0) + 1
        return True

    def now_ns(self):
        return 1_700_000_000_000_000_000

    def frame(self, msg, direction="rx", bus="can0", log_time_ns=None):
        return self._count(f"frame_{direction}")

    def signals(self, message_name, log_time_ns, values):
        return self._count("signals")

    def state(self, log_time_ns, outputs):
        return self._count("state")

    def stats(self, log_time_ns, values):
        return self._count("stats")

    def event(self, log_time_ns, kind, detail=None):
        return self._count(f"event_{kind}")


class SwitchProbe:
    """A peer that notes the GIL switch interval while the loop runs."""

    def __init__(self):
        self.seen = set()

    def poll(self, now_ns):
        self.seen.add(sys.getswitchinterval())


@pytest.mark.parametrize("shares_gil", [False, True])
def test_the_loop_uses_the_sink_through_the_protocol_only(mapping, shares_gil):
    bus = can.Bus(interface="virtual", channel=f"strict-{shares_gil}")
    emu_bus = can.Bus(interface="virtual", channel=f"strict-{shares_gil}")
    ft = FakeTime()
    sink = StrictSink(shares_gil)
    probe = SwitchProbe()
    before = sys.getswitchinterval()
    emu = EcmEmulator(emu_bus, mapping, clock=ft.clock)
    gw = Gateway(bus, powertrain.Model(powertrain.load_params(), dt_s=0.001), mapping,
                 config=GatewayConfig(realtime=False, stats_interval_s=0.5), recorder=sink,
                 peers=(emu, probe), clock=ft.clock)
    s = gw.run(1.2, waiter=ft, install_signal_handlers=False)
    bus.shutdown()
    emu_bus.shutdown()
    assert sys.getswitchinterval() == before
    # a sink sharing the GIL gets the short switch interval while the loop runs; one that does not, not
    (seen,) = probe.seen
    assert seen == (pytest.approx(GatewayConfig().switch_interval_s) if shares_gil else before)
    c = sink.calls
    assert c["state"] == 1200 and c["stats"] == 2 and c["event_start"] == 1 and c["event_stop"] == 1
    assert c["frame_rx"] == s["rx"]["frames"] and c["frame_tx"] == s["tx"]["sent"]
    assert c["signals"] == sum(s["rx"]["ok"].values())


def test_without_a_recorder_the_loop_holds_a_null_recorder(mapping):
    bus = can.Bus(interface="virtual", channel="null-rec")
    ft = FakeTime()
    try:
        gw = Gateway(bus, powertrain.Model(powertrain.load_params(), dt_s=0.001), mapping,
                     config=GatewayConfig(realtime=False), clock=ft.clock)
        assert isinstance(gw.recorder, NullRecorder)
        assert gw.run(0.05, waiter=ft, install_signal_handlers=False)["cycles"] == 50
    finally:
        bus.shutdown()
