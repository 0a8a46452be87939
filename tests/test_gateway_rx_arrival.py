"""A frame's arrival time is its bus timestamp, also for frames that arrive while the cycle drains.

Seen in the vcan suite on a busy host (issue 10, item 11): at 25 Hz the drain of one cycle lasts up to
half a period, and a frame that arrived during it was given the cycle's wake time as its arrival (its
timestamp looked "in the future" against that).  Moved earlier than it arrived, a genuine
TRANS_SOLENOID_CURRENT frame was then rejected by the sequence checker as ``too_early``.  Here the
ECM's own frames (the emulator's, captured) arrive on their 10 ms grid, and every read costs 3 ms of
simulated time (a starved machine), so each drain reads frames that arrived after it began."""
from __future__ import annotations

import can
from fake_time import FakeTime

from gateway.ecm.emulator import EcmEmulator
from gateway.loop import Gateway, GatewayConfig
from gateway.mapping import load_mapping
from gateway.rx import arrival_ns
from gateway.session import build_model as make_model

MS = 1_000_000
NAME = "TRANS_SOLENOID_CURRENT"


def _ecm_frames(mapping, n: int) -> list[can.Message]:
    """``n`` consecutive frames of NAME as the emulator sends them (valid counters and checksums)."""
    tx = can.Bus(interface="virtual", channel="arrival-capture")
    rx = can.Bus(interface="virtual", channel="arrival-capture")
    fid = mapping.codec.by_name[NAME].frame_id
    t = [0]
    try:
        emu = EcmEmulator(tx, mapping, clock=lambda: t[0])
        emu.start(0)
        out: list[can.Message] = []
        while len(out) < n:
            t[0] += MS
            emu.poll(t[0])
            while (m := rx.recv(timeout=0)) is not None:
                if m.arbitration_id == fid:
                    out.append(m)
        return out
    finally:
        tx.shutdown()
        rx.shutdown()


class _TimedBus(can.BusABC):
    """Frames that arrive at given times of a FakeTime; every read costs ``read_ns`` of it."""

    def __init__(self, ft: FakeTime, frames: list[tuple[int, can.Message]], read_ns: int):
        self.ft, self.frames, self.read_ns = ft, frames, read_ns
        self.offset = lambda: 0            # the gateway's log-time offset (bound after it is built)
        self.i = 0
        super().__init__(channel="timed")

    def _recv_internal(self, timeout):
        if self.i < len(self.frames) and self.frames[self.i][0] <= self.ft.t:
            arr, m = self.frames[self.i]
            self.i += 1
            self.ft.t += self.read_ns
            msg = can.Message(arbitration_id=m.arbitration_id, is_extended_id=True, data=m.data,
                              timestamp=(arr + self.offset()) / 1e9)
            return msg, False
        return None, False

    def send(self, msg, timeout=None):
        pass


def test_a_frame_that_arrives_during_the_drain_keeps_its_own_arrival_time():
    mapping = load_mapping()
    ft = FakeTime()
    first = ft.t + 100 * MS + 1 * MS
    frames = [(first + i * 10 * MS, m) for i, m in enumerate(_ecm_frames(mapping, 60))]
    bus = _TimedBus(ft, frames, read_ns=3 * MS)
    gw = Gateway(bus, make_model(25.0), mapping, clock=ft.clock,
                 config=GatewayConfig(rate_hz=25.0, realtime=False, j1939=False))
    bus.offset = lambda: gw._wall_offset_ns
    s = gw.run(0.8, waiter=ft, install_signal_handlers=False)
    rx = s["rx"]
    assert rx["rejected"][NAME] == {}, rx["rejected"]
    assert rx["ok"][NAME] + rx["sequence"][NAME]["sync"] >= 50
    assert rx["sequence"][NAME]["lost"] == 0


def test_arrival_ns_reads_the_clock_only_for_a_frame_stamped_after_the_drain_began():
    reads = []

    def clock():
        reads.append(1)
        return 1_030 * MS

    off = 5 * MS
    now = 1_000 * MS
    assert abs(arrival_ns((990 * MS + off) / 1e9, now, off, clock) - 990 * MS) < 1_000 and not reads
    assert abs(arrival_ns((1_020 * MS + off) / 1e9, now, off, clock) - 1_020 * MS) < 1_000 and len(reads) == 1
    assert arrival_ns((1_040 * MS + off) / 1e9, now, off, clock) == now     # later than the clock: bogus
    assert arrival_ns((1_020 * MS + off) / 1e9, now, off) == now            # no clock: the drain time
    assert arrival_ns(0.0, now, off, clock) == now                          # no timestamp
    assert arrival_ns((now - 2_000 * MS + off) / 1e9, now, off, clock) == now   # older than 1 s


def test_the_clock_offset_is_taken_from_the_shortest_bracket():
    """A preemption between the two clock reads (here 7 ms, in the first sample) does not shift the
    offset: the sample with the shortest bracket of monotonic reads is used."""
    from gateway.rt import clock_offset_ns
    mono_t = [0]
    jumps = iter([7 * MS] + [0] * 100)

    def mono():
        mono_t[0] += 1_000
        return mono_t[0]

    def wall():
        mono_t[0] += next(jumps)               # preempted right after the wall clock was read
        return 5_000 * MS + mono_t[0]

    assert abs(clock_offset_ns(wall, mono) - 5_000 * MS) <= 1_000
    mono_t[0] = 0
    jumps = iter([7 * MS] + [0] * 100)
    assert abs(clock_offset_ns(wall, mono, samples=1) - 5_000 * MS) > 3 * MS   # one sample: shifted
