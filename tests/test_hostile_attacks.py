"""Issue 9, item 1: a frame the ECM did not send never reaches the model.

The real gateway, the real ECM emulator and an attacker share a python-can ``virtual`` bus in
simulated time (a fake clock that jumps to each deadline: deterministic, nothing depends on the
machine's load).  The ECM drives the demo's shift reversal (its solenoids change: a stale replay would
show).  After each cycle a checker reads the model's solenoid inputs and holds them against what the
genuine ECM sent: every change of the inputs is to the state of the latest genuine frame the gateway
has received (or the one before it, which the gateway holds back for one frame while the ECM's
identifier is noisy, until the next frame confirms it), or to the fail-safe (all released) with the
watchdog in RELEASE; never a state the ECM did not send, never an older genuine state.  The attacks
are those measured in the issue: a crafted tie-up with the next counter and the public checksum right
after every genuine frame, replays of frame k-1, k-5 and k-15 right after frame k, random data at 100
and 1000 frames/s, remote frames.
"""
from __future__ import annotations

import random

import can
import pytest
from fake_time import FakeTime

from gateway.checksums import seal_j1939_tsc1
from gateway.demo_scenarios import build_scenario
from gateway.ecm.emulator import EcmEmulator
from gateway.ecm.faults import FaultPlan
from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import load_mapping
from gateway.scenario_input import ScenarioOperator
from gateway.session import build_model
from gateway.watchdog import RELEASE, STATE_NAMES
from powertrain.signals import IN

STATE_ID = 0x0CFF1003
SOL = [IN[f"solenoid_{i}"] for i in range(1, 7)]
FAILSAFE = (0.0,) * 6
SCALE = 0.2                       # the shift reversal in 3.8 s
ATTACK_FROM_S = 0.3               # the second node joins once the gateway trusts the ECM


@pytest.fixture(scope="module")
def mapping():
    return load_mapping()


class Attacker:
    """A second node on the bus (a peer polled after each cycle, like the emulator): it logs the
    genuine solenoid frames and injects its own."""

    def __init__(self, bus, mapping, kind, wall_offset_ns, start_ns=None):
        self.bus = bus
        self.kind = kind
        self.start_ns = start_ns          # None: from the first frame on
        self.mc = mapping.rx[STATE_ID].mc
        self.off = wall_offset_ns
        self.genuine: list[tuple[int, tuple, int]] = []      # (sent at, solenoids, counter)
        self.sent = 0
        self.first_ns = None              # when the first foreign frame was sent
        self.rng = random.Random(f"issue9-{kind}")
        self.next_random = 0

    def _send(self, data, now, **kw):
        self.bus.send(can.Message(arbitration_id=STATE_ID, is_extended_id=True, data=data,
                                  timestamp=(now + 100_000 + self.off) / 1e9, check=False, **kw))
        self.sent += 1
        if self.first_ns is None:
            self.first_ns = now

    def poll(self, now):
        for msg in iter(lambda: self.bus.recv(timeout=0), None):
            if msg.arbitration_id != STATE_ID:
                continue
            vals = self.mc.decode_values(msg.data)
            self.genuine.append((now, tuple(float(v) for v in vals[:6]), int(msg.data[7] & 0x0F), bytes(msg.data)))
            k = len(self.genuine) - 1
            kind = self.kind if self.start_ns is None or now >= self.start_ns else "none"
            if kind == "crafted":
                v = list(vals)
                v[:6] = (1, 1, 0, 0, 0, 0)                  # a tie-up the ECM never commands
                counter = (self.genuine[-1][2] + 1) & 0x0F
                self._send(seal_j1939_tsc1(STATE_ID, self.mc.encode_values(v), counter), now)
            elif kind.startswith("replay-"):
                n = int(kind.split("-")[1])
                if k >= n:
                    self._send(self.genuine[k - n][3], now)
        if self.start_ns is not None and now < self.start_ns:
            return
        if self.kind.startswith("random-") or self.kind == "remote":
            rate = 1000 if self.kind == "remote" else int(self.kind.split("-")[1])
            period = 1_000_000_000 // rate
            if self.next_random == 0:
                self.next_random = now
            while self.next_random <= now:
                self.next_random += period
                if self.kind == "remote":
                    self._send(None, now, is_remote_frame=True, dlc=8)
                else:
                    self._send(bytes(self.rng.getrandbits(8) for _ in range(8)), now)


class Checker:
    """After each cycle: the model's solenoid inputs against the genuine frames (see the docstring)."""

    def __init__(self, gw, attacker):
        self.gw = gw
        self.att = attacker
        self.prev = None
        self.cycles = 0
        self.violations: list[tuple] = []
        self.changes = 0
        self.failsafe_cycles = 0

    def poll(self, now):
        self.cycles += 1
        cur = tuple(float(self.gw.model.inputs[i]) for i in SOL)
        # genuine frames the gateway has drained: sent in an earlier poll than this one
        drained = [g for g in self.att.genuine if g[0] < now]
        if cur == FAILSAFE and self.gw.wd.state != 1:       # not RUNNING: the fail-safe (or held zeros)
            self.failsafe_cycles += 1
        if cur != self.prev:
            self.changes += 1
            recent = {g[1] for g in drained[-3:]}       # the latest, or held back one frame (or a lost one)
            ok = (cur == FAILSAFE and self.gw.wd.state == RELEASE) or cur in recent
            if not ok and not (self.prev is None and cur == FAILSAFE):
                self.violations.append((self.cycles, cur, drained[-1][1] if drained else None,
                                        STATE_NAMES[self.gw.wd.state]))
        if drained and cur != FAILSAFE and cur not in {g[1] for g in drained}:
            self.violations.append((self.cycles, cur, "never sent"))
        self.prev = cur


def run_attack(mapping, kind, faults=(), from_start=False):
    channel = f"hostile-{kind}-{from_start}"
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)]
    try:
        ft = FakeTime()
        emu = EcmEmulator(buses[1], mapping, faults=FaultPlan(faults), clock=ft.clock)
        start = None if from_start else ft.t + int(ATTACK_FROM_S * 1e9)
        att = Attacker(buses[2], mapping, kind, emu._wall_offset_ns, start)
        scenario = build_scenario("shift_reversal", SCALE)
        gw = Gateway(buses[0], build_model(1000.0), mapping, operator=ScenarioOperator(scenario),
                     config=GatewayConfig(realtime=False), clock=ft.clock, peers=())
        chk = Checker(gw, att)
        gw.peers = [emu, att, chk]
        s = gw.run(scenario.duration_s, waiter=ft, install_signal_handlers=False)
    finally:
        for b in buses:
            b.shutdown()
    return s, att, chk, emu


def report(kind, s, att, chk):
    st = s["rx"]
    print(f"\n[hostile] {kind}: attacker frames {att.sent}, genuine {len(att.genuine)}, ok "
          f"{st['ok']['TRANS_SOLENOID_STATE']}, rejected {st['rejected']['TRANS_SOLENOID_STATE']}, "
          f"sequence {st['sequence']['TRANS_SOLENOID_STATE']}, remote {st['remote_frames']}, watchdog "
          f"{ {k: s['watchdog'][k] for k in ('state', 'timeouts', 'releases', 'recoveries')} }, "
          f"input changes {chk.changes}, fail-safe cycles {chk.failsafe_cycles}, gears {s['gear_sequence']}")


def test_the_genuine_ecm_alone_is_followed_exactly(mapping):
    s, att, chk, _ = run_attack(mapping, "none")
    report("none", s, att, chk)
    assert chk.violations == [] and chk.changes >= 4            # the ECM shifted: inputs changed
    assert s["rx"]["rejected_total"] == 0 and s["watchdog"]["timeouts"] == 0
    assert s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]["lost"] == 0
    assert s["rx"]["ok"]["TRANS_SOLENOID_STATE"] == len(att.genuine) - 1       # one sync frame
    assert "2R" in s["gear_sequence"]


@pytest.mark.parametrize("kind", ["crafted", "replay-1", "replay-5", "replay-15"])
def test_a_second_producer_is_detected_and_never_reaches_the_model(mapping, kind):
    s, att, chk, _ = run_attack(mapping, kind)
    report(kind, s, att, chk)
    assert chk.violations == []
    rej = s["rx"]["rejected"]["TRANS_SOLENOID_STATE"]
    seq = s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]
    # detected at the third foreign frame; then held and released as for silence, until the end
    assert seq["duplicate_detections"] == 1 and seq["state"] == "duplicate"
    before = sum(1 for g in att.genuine if g[0] <= att.first_ns)     # trusted before the attack
    assert s["rx"]["ok"]["TRANS_SOLENOID_STATE"] <= before + 3
    first = {"crafted": "too_early", "replay-1": "counter_backward", "replay-5": "counter_backward",
             "replay-15": "too_early"}[kind]
    after = len(att.genuine) - before
    assert rej[first] >= 1 and rej["duplicate_producer"] >= after + att.sent - 10
    assert s["watchdog"]["releases"] == 1 and s["watchdog"]["state"] == "release"
    assert any(e[1] == "duplicate_producer" for e in s["events"])


def test_two_producers_from_the_start_are_never_trusted(mapping):
    """A crafted stream interleaved with the ECM's from the first frame: no sequence synchronises, the
    fail-safe holds the clutches released for the whole run (as for a silent ECM)."""
    s, att, chk, _ = run_attack(mapping, "crafted", from_start=True)
    report("crafted from the start", s, att, chk)
    assert chk.violations == [] and chk.changes <= 1
    assert s["rx"]["ok"]["TRANS_SOLENOID_STATE"] == 0 and s["watchdog"]["state"] == "release"
    assert s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]["state"] == "syncing"


def test_the_replay_tool_stops_and_the_ecm_is_trusted_again(mapping):
    """``duplicate_producer`` lasts until one sequence remains: the ECM alone recovers the gateway."""
    channel = "hostile-stop"
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)]
    try:
        ft = FakeTime()
        emu = EcmEmulator(buses[1], mapping, clock=ft.clock)
        att = Attacker(buses[2], mapping, "replay-5", emu._wall_offset_ns, ft.t + int(ATTACK_FROM_S * 1e9))
        scenario = build_scenario("shift_reversal", SCALE)
        gw = Gateway(buses[0], build_model(1000.0), mapping, operator=ScenarioOperator(scenario),
                     config=GatewayConfig(realtime=False), clock=ft.clock)
        chk = Checker(gw, att)
        t_stop = 1.0

        class Stopper:
            def poll(self, now):
                if gw.t0 is not None and (now - gw.t0) / 1e9 > t_stop:
                    att.kind = "none"

        gw.peers = [emu, Stopper(), att, chk]
        s = gw.run(scenario.duration_s, waiter=ft, install_signal_handlers=False)
    finally:
        for b in buses:
            b.shutdown()
    report("replay-5 until 1 s", s, att, chk)
    assert chk.violations == []
    seq = s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]
    assert seq["duplicate_detections"] == 1 and seq["state"] == "trusted" and seq["resyncs"] == 1
    assert s["watchdog"]["recoveries"] == 1 and s["watchdog"]["state"] == "running"
    assert "2R" in s["gear_sequence"]                               # the shifts after 1 s were applied


@pytest.mark.parametrize("kind", ["random-100", "random-1000", "remote"])
def test_noise_on_the_ecm_id_is_rejected_and_the_ecm_keeps_the_model(mapping, kind):
    s, att, chk, _ = run_attack(mapping, kind)
    report(kind, s, att, chk)
    assert chk.violations == []
    rej = s["rx"]["rejected"]["TRANS_SOLENOID_STATE"]
    seq = s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]
    assert seq["duplicate_detections"] == 0 and seq["state"] == "trusted"
    assert s["watchdog"]["timeouts"] == 0 and s["watchdog"]["releases"] == 0
    assert "2R" in s["gear_sequence"]
    if kind == "remote":
        assert s["rx"]["ok"]["TRANS_SOLENOID_STATE"] == len(att.genuine) - 1      # every genuine frame
        # all but the last (sent after the last cycle's drain)
        assert rej == {} and att.sent - 1 <= s["rx"]["remote_frames"] <= att.sent and att.sent > 3000
        assert s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]["remote"] == s["rx"]["remote_frames"]
    else:
        # the genuine frames are held while the id is noisy and trusted when the next one confirms
        # them: (almost) every one reaches the model, one frame later
        assert s["rx"]["ok"]["TRANS_SOLENOID_STATE"] >= 0.95 * len(att.genuine)
        assert rej["bad_checksum"] > 0.8 * att.sent and seq["held"] > 0


def test_every_third_frame_corrupt_costs_only_those_frames(mapping):
    """Issue 9: with every 3rd frame corrupt the next good one was a counter_skip and the fail-safe
    released for 1.5 s."""
    s, att, chk, emu = run_attack(mapping, "none", faults=("bad_checksum:0.5:inf:3",))
    report("bad_checksum every 3rd", s, att, chk)
    rej = s["rx"]["rejected"]["TRANS_SOLENOID_STATE"]
    assert set(rej) == {"bad_checksum"} and rej["bad_checksum"] >= 100
    assert s["rx"]["sequence"]["TRANS_SOLENOID_STATE"]["lost"] >= rej["bad_checksum"] - 2
    assert s["watchdog"]["timeouts"] == 0 and chk.violations == []
    assert "2R" in s["gear_sequence"]
