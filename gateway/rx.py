"""The gateway's receive path: frame validation, per-message receive state, the cab's frames.

Validation (pure, :func:`validate_ecm_frame`) applies to every frame of an ``[[ecm_messages]]``
message, in this order; the first failure rejects the frame (counted per message and reason, never
seen by the model) and costs only that frame (the sequence state is not touched):

1. DLC equals the DBC length (``wrong_dlc``);
2. the checksum, through the function the mapping bound for this message
   (:mod:`gateway.checksums`; ``bad_checksum``; the counter of a corrupt frame is not trusted);
3. every signal inside its DBC range (``out_of_range``).

Then, for a message with an alive counter, its sequence (:class:`gateway.sequence.SequenceChecker`,
AUTOSAR E2E / opendbc style): judged against the last *trusted* counter; ``counter_repeat``,
``counter_skip``, ``counter_backward``, ``too_early`` reject without resynchronising;
``duplicate_producer`` while two sequences interleave; frames of a sequence being synchronised are
counted as ``sync`` (not rejections); jumps within ``max_delta_counter`` count ``lost`` frames; while
other frames are rejected on the identifier, an in-sequence frame is ``held`` until the next one
confirms it (then its values are applied).
Remote frames on an ECM identifier are counted apart (``remote``) and touch neither the sequence nor
the watchdog; CAN FD frames are counted (``fd_frames``) and never taken for an ECM frame
(``fd_frame``).

:class:`Receiver` holds one :class:`RxState` per ECM message (the counter reference, the last valid
values, counts) and handles one received frame at a time (:meth:`Receiver.on_frame`): error frames
and unknown identifiers are counted; a trusted ECM frame feeds the ECM watchdog and, only while the
watchdog is RUNNING, writes its mapped values into the model's inputs; the ECM's gear reports are
logged; a solenoid change starts a latency probe.  Without an operator source the operator controls
come from the cab's frames (:meth:`Receiver.on_cab`; silence for ``cab_timeout_ms`` releases the
accelerator, :meth:`Receiver.cab_timed_out`).  Watchdog transitions (:meth:`Receiver.on_watchdog`) apply
the fail-safe values, or on recovery the latest valid frame of every message.

The receiver is bound to its collaborators when the loop starts (:meth:`Receiver.start`: the
model's input array, the record sink's methods, the time base); the per-frame code is then attribute
and local access only.  Times are passed in; the loop's clock (``Receiver(clock=...)``, injected) is
read only for a frame whose bus timestamp is later than the drain's start (:func:`arrival_ns`).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import can
import numpy as np
import numpy.typing as npt

from gateway import rt
from gateway.bus import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, error_frame_classes
from gateway.interfaces import NullRecorder, OperatorState, RecordSink
from gateway.mapping import RxSpec, SignalMapping
from gateway.memo import remember
from gateway.sequence import (
    COUNTER_BACKWARD,
    COUNTER_REPEAT,
    COUNTER_SKIP,
    DUPLICATE_PRODUCER,
    HELD,
    MIN_INTERVALS,
    SEQUENCE_REJECTS,
    SYNC,
    TOO_EARLY,
    SequenceChecker,
)
from gateway.stats import Counters
from gateway.telemetry import CYCLE_MISMATCH, MAX_UNKNOWN_IDS, Telemetry
from gateway.watchdog import RELEASE, RUNNING, STARTING, STATE_NAMES, EcmWatchdog

# ------------------------------------------------------------------------------------------------
# frame validation (pure)

OK = "ok"
WRONG_DLC = "wrong_dlc"
BAD_CHECKSUM = "bad_checksum"
OUT_OF_RANGE = "out_of_range"
FD_FRAME = "fd_frame"
#: every reason a frame of an ECM message is rejected for (frame checks, then the sequence's)
REJECT_REASONS = (WRONG_DLC, BAD_CHECKSUM, OUT_OF_RANGE, FD_FRAME) + SEQUENCE_REJECTS
__all__ = ["OK", "WRONG_DLC", "BAD_CHECKSUM", "OUT_OF_RANGE", "FD_FRAME", "COUNTER_REPEAT", "COUNTER_SKIP",
           "COUNTER_BACKWARD", "TOO_EARLY", "DUPLICATE_PRODUCER", "SYNC", "REJECT_REASONS",
           "validate_ecm_frame", "arrival_ns", "RxState", "Receiver"]

#: a frame timestamp further than this in the past is not trusted as its arrival time
MAX_FRAME_AGE_NS = 1_000_000_000
#: the most frame-check verdicts a message keeps (then they are forgotten and found again)
VERDICT_MEMO = 1024


def validate_ecm_frame(spec: RxSpec, arbitration_id: int, data: bytes | bytearray,
                       prev_counter: int = -1) -> tuple[str, Any, int]:
    """The frame checks of one ECM frame.  Returns ``(reason, values, counter)``.

    ``reason`` is :data:`OK`, :data:`WRONG_DLC`, :data:`BAD_CHECKSUM` or :data:`OUT_OF_RANGE`;
    ``values`` is the decoded tuple (None when the frame could not be decoded); ``counter`` is the
    frame's alive counter, -1 if it has none or the frame failed a check (a failed frame's counter is
    not trusted and never reaches the sequence checker).  Order: DLC, checksum, ranges.

    ``prev_counter >= 0``: also the strict +1 rule (``counter_repeat`` / ``counter_skip``), for offline
    checks of a frame stream that must be gapless (the emulator's tests); the receiver leaves it at -1
    and judges the sequence with :class:`gateway.sequence.SequenceChecker`.
    """
    mc = spec.mc
    if len(data) != mc.length:
        return WRONG_DLC, None, -1
    values = mc.decode_values(data)
    check = spec.check
    if check is not None and not check(arbitration_id, data, values):
        return BAD_CHECKSUM, values, -1
    if mc.check_range(values) is not None:
        return OUT_OF_RANGE, values, -1
    if spec.counter_idx < 0:
        return OK, values, -1
    counter = values[spec.counter_idx]
    if prev_counter >= 0:
        d = (counter - prev_counter) & 0x0F
        if d != 1:
            return (COUNTER_REPEAT if d == 0 else COUNTER_SKIP), values, counter
    return OK, values, counter


def arrival_ns(timestamp_s: float, now_ns: int, wall_offset_ns: int,
               clock: Callable[[], int] | None = None) -> int:
    """A frame's arrival on the monotonic clock: its bus timestamp (epoch seconds, shifted by the
    log-time offset) when that is set, not in the future and less than 1 s old; else ``now_ns``
    (the drain time).

    "Not in the future" is judged against the time the frame was read, not the drain's start:
    ``now_ns`` is the time the cycle woke, and a drain of up to half a period (more on a starved
    machine) reads frames that arrived after it.  Those keep their own timestamp when ``clock()``
    (read only then) says they are in the past.  Clamping them to ``now_ns`` moved a frame earlier
    than it arrived, up to the drain's length, and the sequence checker's "not sooner than the ECM
    can send" rule then rejected a genuine frame as ``too_early`` (seen in the vcan suite on a busy
    host: one TRANS_SOLENOID_CURRENT frame at 25 Hz)."""
    if timestamp_s:
        t = int(timestamp_s * 1e9) - wall_offset_ns
        if t <= now_ns:
            if now_ns - t < MAX_FRAME_AGE_NS:
                return t
        elif clock is not None and t <= clock():
            return t
    return now_ns


# ------------------------------------------------------------------------------------------------
# receive state

class RxState:
    """One ECM message's receive state."""

    __slots__ = ("spec", "seq", "ok", "rejected", "name", "last_values", "watched",
                 "solenoid", "last_ok_ns", "sync", "remote", "dup_seen", "cycle_told", "pend_values",
                 "pend_arr", "verdicts")

    def __init__(self, spec: RxSpec, solenoid_inputs: set[int]):
        self.spec = spec
        #: the alive counter's sequence (None: the message has no counter)
        self.seq: SequenceChecker | None = None
        if spec.counter_idx >= 0:
            self.seq = SequenceChecker(int((spec.mc.cycle_time_ms or 0) * 1_000_000),
                                       spec.max_delta_counter, spec.sync_frames,
                                       min_gap_cycles=spec.min_gap_cycles)
        self.ok = 0
        self.sync = 0              # frames of a sequence being synchronised (not applied, not rejected)
        self.remote = 0            # remote frames on this identifier (counted apart)
        self.dup_seen = 0          # duplicate-producer detections already reported as an event
        self.cycle_told = False    # the measured cycle has been reported (event ecm_cycle)
        self.pend_values: Any = None   # the values of the frame held for confirmation (gateway.sequence)
        self.pend_arr = 0
        self.rejected = Counters()
        self.name = spec.mc.name
        self.last_values: tuple | None = None
        self.watched = spec.watchdog
        #: a change of one of its inputs starts a solenoid latency probe
        self.solenoid = any(mi in solenoid_inputs for _, mi, _, _ in spec.slots)
        self.last_ok_ns: int | None = None
        #: (identifier, payload) -> validate_ecm_frame's verdict: a pure function of the two, and an
        #: ECM's payloads repeat (its values hold for seconds, the counter cycles through 16)
        self.verdicts: dict[tuple[int, bytes], tuple[str, Any, int]] = {}

    @property
    def prev_counter(self) -> int:
        """The last trusted alive counter (-1: none, or no counter)."""
        return self.seq.ref if self.seq is not None else -1

    def summary(self) -> dict:
        """What the summary says about this message beyond ok / rejected."""
        out: dict[str, Any] = {"sync": self.sync, "remote": self.remote}
        if self.seq is not None:
            out.update(self.seq.summary())
        dbc = self.spec.mc.cycle_time_ms
        if dbc:
            out["dbc_cycle_ms"] = float(dbc)
        return out


class Receiver:
    """Everything the loop does with one received frame (see the module docstring)."""

    def __init__(self, mapping: SignalMapping, *, watchdog: EcmWatchdog, telemetry: Telemetry,
                 op: OperatorState, cab_mode: bool, solenoid_inputs: set[int], channel_name: str,
                 max_events_per_reason: int, clock: Callable[[], int] = rt.now_ns):
        self.mapping = mapping
        #: the loop's clock: read only for a frame stamped after the drain's start (arrival_ns)
        self.clock = clock
        self.wd = watchdog
        self.tel = telemetry
        self.op = op
        self.cab_mode = cab_mode
        self.channel_name = channel_name
        self.max_events_per_reason = max_events_per_reason
        self.states: dict[int, RxState] = {fid: RxState(s, solenoid_inputs) for fid, s in mapping.rx.items()}
        self.failsafe = [fs for r in self.states.values() for fs in r.spec.failsafe]
        self.cab_spec = mapping.operator_rx
        self.cab_id = mapping.operator_rx.mc.frame_id if mapping.operator_rx is not None else None
        self.direction_names = {v: k for k, v in mapping.direction_values.items()}
        #: identifiers the gateway sends itself (seen on the bus: counted apart)
        self.own_ids = {t.mc.frame_id for t in mapping.tx}
        if mapping.status_tx is not None:
            self.own_ids.add(mapping.status_tx.mc.frame_id)
        if mapping.operator_tx is not None and not cab_mode:
            self.own_ids.add(mapping.operator_tx.mc.frame_id)
        # cab frames: the last valid one, and whether its silence has been reported
        self.cab_last_ns: int | None = None
        self.cab_silent = False
        # bound by start()
        self.inputs: npt.NDArray[np.float64] = np.zeros(0)
        self.sink: RecordSink = NullRecorder()
        self.t0 = 0
        self.wall_offset_ns = 0
        #: J1939 (gateway.j1939.hook): ``j1939(msg, now) -> bool`` takes the network-management,
        #: transport and DM frames; ``pgn_lookup(can_id)`` -> the DBC id of the ECM message by PGN
        self.j1939: Any = None
        self.pgn_lookup: Any = None

    def start(self, t0: int, inputs: npt.NDArray[np.float64], sink: RecordSink, wall_offset_ns: int) -> None:
        """Bind to a run starting at ``t0``: no counter reference yet, fail-safe inputs until the
        ECM speaks."""
        self.t0 = t0
        self.inputs = inputs
        self.sink = sink
        self.wall_offset_ns = wall_offset_ns
        for r in self.states.values():
            if r.seq is not None:
                r.seq.reset()
            r.cycle_told = False
        for mi, v in self.failsafe:
            inputs[mi] = v

    # ---------------------------------------------------------------------------------------------
    def on_frame(self, msg: can.Message, now: int, k: int) -> None:
        """One received frame at ``now`` (the drain time of cycle ``k``)."""
        tel = self.tel
        tel.rx_total += 1
        sink = self.sink
        sink.frame(msg, direction="rx", bus=self.channel_name)
        if msg.is_error_frame:
            tel.error_frames += 1
            cls = error_frame_classes(msg)
            if cls & CAN_ERR_BUSOFF:
                tel.bus_off_frames += 1
                tel.bus_off = True
            if cls & CAN_ERR_RESTARTED:
                tel.bus_restarts += 1
                tel.bus_off = False          # the controller is back on the bus
            return
        fid = msg.arbitration_id
        r = self.states.get(fid)
        if r is None and self.pgn_lookup is not None and msg.is_extended_id:
            alias = self.pgn_lookup(fid)           # item 5 of issue 12: matched by PGN
            if alias is not None:
                r = self.states.get(alias)
        if msg.is_fd:
            tel.fd_frames += 1
        if msg.is_remote_frame:
            tel.remote_frames += 1
            if r is not None:
                r.remote += 1                # no data: neither the sequence nor the watchdog hears it
                return
        if r is None or msg.is_extended_id != r.spec.mc.is_extended or msg.is_remote_frame:
            if fid == self.cab_id and self.cab_mode and not msg.is_remote_frame:
                self.on_cab(msg, now)
                return
            if fid in self.own_ids:
                tel.own_echo += 1
                return
            if self.j1939 is not None and self.j1939(msg, now):
                return
            tel.unknown_total += 1
            u = tel.unknown_ids
            if fid in u or len(u) < MAX_UNKNOWN_IDS:
                u[fid] = u.get(fid, 0) + 1
            else:
                tel.unknown_ids_unlisted += 1       # bounded: the first MAX_UNKNOWN_IDS ids are listed
            return
        data = msg.data
        spec = r.spec
        values: Any
        if msg.is_fd:
            reason, values, counter = FD_FRAME, None, -1
        else:
            key = (fid, bytes(data))
            verdicts = r.verdicts
            verdict = verdicts.get(key)
            if verdict is None:
                verdict = remember(verdicts, key, validate_ecm_frame(spec, fid, data), VERDICT_MEMO)
            reason, values, counter = verdict
        # arrival_ns(), inlined (every frame that passed the checks)
        arr = now
        ts = msg.timestamp
        if ts:
            t = int(ts * 1e9) - self.wall_offset_ns
            if t <= now:
                if now - t < MAX_FRAME_AGE_NS:
                    arr = t
            elif t <= self.clock():               # arrived during the drain, after the cycle woke
                arr = t
        seq = r.seq
        if reason is OK and seq is not None:
            reason = seq.check(counter, arr)
            if seq.confirmed:                     # the frame held before this one is trusted now
                self._accept(r, r.pend_values, r.pend_arr, now)
            if reason == HELD:                    # in sequence; trusted when the next frame confirms it
                r.pend_values = values
                r.pend_arr = arr
                return
            if reason == SYNC:
                r.sync += 1
                return
            if reason == DUPLICATE_PRODUCER and seq.duplicate_detections != r.dup_seen:
                r.dup_seen = seq.duplicate_detections
                tel.event(now, "duplicate_producer", {"message": r.name, "counter": counter})
        elif seq is not None:
            seq.foreign(arr)                      # noise on the ECM's id: hold frames for confirmation
        if reason != OK:
            r.rejected.inc(reason)
            if r.watched:
                self.wd.frame_bad()
            n = tel.event_counts.get(reason, 0)
            if n < self.max_events_per_reason:
                tel.event_counts.inc(reason)
                tel.event(now, "frame_rejected", {"message": r.name, "reason": reason,
                                                  "data": bytes(data).hex(), "dlc": len(data)})
            return
        self._accept(r, values, arr, now)

    def _accept(self, r: RxState, values: Any, arr: int, now: int) -> None:
        """A trusted frame of ``r`` (arrived at ``arr``, handled at ``now``): counted, recorded, the
        watchdog fed, its values into the model while the watchdog is RUNNING."""
        tel = self.tel
        spec = r.spec
        seq = r.seq
        r.ok += 1
        r.last_values = values
        r.last_ok_ns = now
        if seq is not None and seq.intervals == MIN_INTERVALS and not r.cycle_told:
            self._tell_cycle(r, now)
        self.sink.signals(r.name, arr + self.wall_offset_ns, values)
        wd = self.wd
        if r.watched:
            before = wd.state
            st = wd.frame_ok(now)
            if st != before:
                self.on_watchdog(before, st, now)
        rep = spec.reports
        if rep:
            sel = values[rep["selected_gear"]] if "selected_gear" in rep else 0
            cur = values[rep["current_gear"]] if "current_gear" in rep else 0
            if tel.last_ecm != (sel, cur):
                tel.last_ecm = (sel, cur)
                tel.ecm_gear_change(round((now - self.t0) / 1e9, 3), sel, cur)
        if wd.state != RUNNING or not spec.slots:       # wd.applies_frames, inlined
            return
        inp = self.inputs
        changed = False
        for vi, mi, scale, offset in spec.slots:
            v = values[vi] * scale + offset
            if inp[mi] != v:
                inp[mi] = v
                changed = True
        if changed and r.solenoid:
            tel.pending_sol.append(arr)

    def _tell_cycle(self, r: RxState, now: int) -> None:
        """The ECM's cycle of this message has just been measured: an event, a warning if it is more
        than 25 % off the DBC's (the watchdog timeout and the gap rule assume the DBC's)."""
        r.cycle_told = True
        m = r.seq.measured_cycle_ms if r.seq is not None else None
        dbc = r.spec.mc.cycle_time_ms
        if m is None or not dbc:
            return
        off = abs(m - dbc) > CYCLE_MISMATCH * dbc
        self.tel.event(now, "ecm_cycle", {"message": r.name, "measured_ms": round(m, 3), "dbc_ms": dbc,
                                          "mismatch": off})

    def on_cab(self, msg: can.Message, now: int) -> None:
        """A frame of the operator controls message from the cab (cab mode only)."""
        spec = self.cab_spec
        if spec is None:          # no [operator] message: cab_id is None and this is never called
            return
        mc = spec.mc
        tel = self.tel
        if len(msg.data) != mc.length:
            tel.cab_rejected.inc(WRONG_DLC)
            return
        values = mc.decode_values(msg.data)
        if mc.check_range(values) is not None:
            tel.cab_rejected.inc(OUT_OF_RANGE)
            return
        tel.cab_frames += 1
        self.cab_last_ns = now
        self.cab_silent = False
        op = self.op
        names = self.direction_names
        for key, vi in spec.operator.items():
            v = values[vi]
            if key == "direction":
                op.direction = names.get(int(v), "N")
            else:
                setattr(op, key, v)
        off = self.wall_offset_ns
        self.sink.signals(mc.name, arrival_ns(msg.timestamp, now, off, self.clock) + off, values)

    def cab_timed_out(self, now: int, timeout_ms: float) -> None:
        """The cab has been silent for ``timeout_ms`` at ``now``: release the accelerator (once)."""
        self.cab_silent = True
        self.tel.cab_timeouts += 1
        self.op.accel_pct = 0.0
        self.tel.event(now, "cab_silent", {"timeout_ms": timeout_ms})

    def on_watchdog(self, before: int, after: int, now: int) -> None:
        """The ECM watchdog went from ``before`` to ``after`` at ``now``."""
        inp = self.inputs
        if after == RELEASE:
            for mi, v in self.failsafe:
                inp[mi] = v
        elif after == RUNNING and before != STARTING:
            # recovered: apply the latest valid frame of every ECM message at once
            for r in self.states.values():
                lv = r.last_values
                if lv is not None:
                    for vi, mi, scale, offset in r.spec.slots:
                        inp[mi] = lv[vi] * scale + offset
        # the sequences keep their trusted counters through a silence: a frame after it is judged
        # against them (a jump beyond max_delta_counter resynchronises over sync_frames frames)
        self.tel.event(now, "watchdog", {"from": STATE_NAMES[before], "to": STATE_NAMES[after]})

