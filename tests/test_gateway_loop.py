"""The gateway loop itself: cycle accounting, send failures, error frames, signals."""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from fake_time import FakeTime

from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import load_mapping

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def mapping():
    return load_mapping()


def model():
    import powertrain

    return powertrain.Model(powertrain.load_params(), dt_s=0.001)


class Heavy:
    """A peer whose poll takes the time FakeTime.work says (simulated)."""

    def __init__(self, ft):
        self.ft = ft

    def poll(self, now):
        self.ft.t += self.ft.work.get(self.ft.k, 1000)


def test_missed_cycles_and_skip_ahead(mapping):
    bus = can.Bus(interface="virtual", channel="loop-skip")
    ft = FakeTime()
    ft.work[10] = 1_500_000          # cycle 10 runs 1.5 ms: ends after cycle 11's deadline -> missed, skip
    ft.late[20] = 2_700_000          # cycle 20 wakes 2.7 ms late -> missed, 2 deadlines skipped
    gw = Gateway(bus, model(), mapping, operator=None, config=GatewayConfig(realtime=False),
                 clock=ft.clock, peers=(Heavy(ft),))
    s = gw.run(0.1, waiter=ft, install_signal_handlers=False)
    bus.shutdown()
    assert s["missed_cycles"] == 2
    assert s["missed_by_cause"] == {"overran": 1, "woke_late": 1}
    assert s["skipped_deadlines"] == 1 + 2
    assert s["cycles"] == 100 - 3
    assert s["late_cycles"][0][0] == pytest.approx(0.010)


class FlakyBus:
    """Wraps a bus; send() raises like SocketCAN for the sends in ``fail`` (ENOBUFS, bus-off...)."""

    def __init__(self, bus, fail):
        self.bus = bus
        self.fail = fail
        self.n = 0

    def send(self, msg, timeout=None):
        self.n += 1
        err = self.fail(self.n)
        if err is not None:
            raise can.CanOperationError(f"Failed to transmit: {os.strerror(err)}", err)
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)


def test_send_failures_are_counted_and_retried_never_raised(mapping):
    gw_bus = can.Bus(interface="virtual", channel="loop-flaky")
    rx = can.Bus(interface="virtual", channel="loop-flaky")
    # sends 5..40 fail with ENOBUFS (full tx queue), 41..45 with ENETDOWN (bus-off / interface down)
    flaky = FlakyBus(gw_bus, lambda n: errno.ENOBUFS if 5 <= n <= 40 else errno.ENETDOWN if 41 <= n <= 45 else None)
    ft = FakeTime()
    gw = Gateway(flaky, model(), mapping, operator=None, config=GatewayConfig(realtime=False), clock=ft.clock)
    s = gw.run(1.0, waiter=ft, install_signal_handlers=False)
    got = []
    while (m := rx.recv(timeout=0)) is not None:
        got.append(m.arbitration_id)
    gw_bus.shutdown()
    rx.shutdown()
    assert s["cycles"] == 1000 and s["missed_cycles"] == 0
    assert s["tx"]["errors"] == {"ENOBUFS": 36, "ENETDOWN": 5}
    assert s["tx"]["retries"] > 0
    # after the failures everything flows again: ETC1 every 10 ms -> close to 100 frames in 1 s
    assert got.count(0x0CF00280) >= 95


def test_error_frames_and_bus_off_are_counted_and_flagged(mapping):
    gw_bus = can.Bus(interface="virtual", channel="loop-err")
    aux = can.Bus(interface="virtual", channel="loop-err")
    ft = FakeTime()
    gw = Gateway(gw_bus, model(), mapping, operator=None, config=GatewayConfig(realtime=False), clock=ft.clock)
    for _ in range(3):
        aux.send(can.Message(is_error_frame=True, arbitration_id=0x004, data=bytes(8)))   # controller problem
    aux.send(can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8)))        # bus-off
    s = gw.run(0.3, waiter=ft, install_signal_handlers=False)
    status_mc = mapping.status_tx.mc
    flags = [status_mc.decode(m.data)["GatewayFaultFlags"] for m in iter(lambda: aux.recv(timeout=0), None)
             if m.arbitration_id == status_mc.frame_id]
    gw_bus.shutdown()
    aux.shutdown()
    assert s["rx"]["error_frames"] == 4 and s["rx"]["bus_off_frames"] == 1
    assert any(f & 0x20 for f in flags) and all(f & 0x80 for f in flags)


def test_recv_errors_end_the_drain_and_are_counted_by_type(mapping):
    bus = can.Bus(interface="virtual", channel="loop-recv-err")

    class Failing:
        """recv() raises in a few cycles (a socket error, python-can's own error)."""

        def __init__(self):
            self.n = 0

        def send(self, msg, timeout=None):
            bus.send(msg, timeout)

        def recv(self, timeout=None):
            self.n += 1
            if self.n in (5, 9):
                raise can.CanOperationError("recv failed")
            if self.n == 12:
                raise OSError("Network is down")
            return bus.recv(timeout)
    ft = FakeTime()
    gw = Gateway(Failing(), model(), mapping, operator=None, config=GatewayConfig(realtime=False), clock=ft.clock)
    s = gw.run(0.05, waiter=ft, install_signal_handlers=False)
    bus.shutdown()
    assert s["cycles"] == 50 and s["missed_cycles"] == 0
    assert s["rx"]["recv_errors"] == {"CanOperationError": 2, "OSError": 1}


def test_gateway_never_opens_a_bus(mapping, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("Gateway must not open a bus")
    monkeypatch.setattr(can, "Bus", boom)
    monkeypatch.setattr(can.interface, "Bus", boom)

    class Null:
        def send(self, msg, timeout=None):
            pass

        def recv(self, timeout=None):
            return None
    ft = FakeTime()
    s = Gateway(Null(), model(), mapping, operator=None, config=GatewayConfig(realtime=False),
                clock=ft.clock).run(0.05, waiter=ft, install_signal_handlers=False)
    assert s["cycles"] == 50


def test_realtime_run_reports_settings_and_statistics(mapping):
    """A short real run: the summary has the statistics and what real-time settings were applied."""
    bus = can.Bus(interface="virtual", channel="loop-rt")
    gw = Gateway(bus, model(), mapping, operator=None, config=GatewayConfig())
    s = gw.run(0.3, install_signal_handlers=False)
    bus.shutdown()
    for key in ("sched_fifo", "affinity", "mlockall", "wake"):
        assert key in s["realtime"]
    for key in ("applied",):
        assert key in s["realtime"]["sched_fifo"]
    assert s["cycles"] + s["skipped_deadlines"] == 300
    for h in ("wake_lateness", "cycle_time"):
        assert set(s[h]) >= {"p50_us", "p99_us", "max_us"}


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_cleanly_with_summary(tmp_path, sig):
    scen = tmp_path / "s.toml"
    scen.write_text('[scenario]\nname = "s"\nduration_s = 60.0\n'
                    '[accel_pedal_pct]\ntime_s = [0.0]\nvalue = [30.0]\n'
                    '[operator]\ntime_s = [0.0, 0.5]\nevent = ["mode_manual", "lever_F"]\n')
    cmd = [sys.executable, "-m", "gateway.cli", "run", "--interface", "virtual", "--channel", "sigtest",
           "--with-emulator", "--scenario", str(scen), "--json", "--no-realtime", "--log", str(tmp_path / "r.mcap")]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=tmp_path)
    # signal it once the loop runs: the recording has grown by two of its (at least 1 s) flushes, which
    # happen only after the loop started (import and model build can take seconds on a busy machine)
    log, sizes = tmp_path / "r.mcap", set()
    deadline = time.monotonic() + 120
    while len(sizes) < 3 and p.poll() is None and time.monotonic() < deadline:
        if log.exists() and log.stat().st_size > 0:
            sizes.add(log.stat().st_size)
        time.sleep(0.05)
    assert p.poll() is None and len(sizes) >= 3, "the run did not start recording"
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err.decode()             # interrupted: the summary says so, exit 130
    s = json.loads(out)
    assert s["interrupted_by"] == signal.Signals(sig).name
    assert s["cycles"] > 0 and s["cycles"] < 60_000
    assert s["events"][-1][1] == "stop"
    # the recording was flushed and closed: the file is complete and readable
    assert s["recording"]
    from gateway.recording import open_recording
    rec = open_recording(tmp_path / "r.mcap")
    assert rec is not None and (tmp_path / "r.mcap").stat().st_size > 1000
