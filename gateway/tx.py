"""The gateway's send path: each outgoing message on its own schedule, filled by a function bound at start.

Every outgoing message (the model's speed frames, the cab's controls when a scenario plays the cab,
the gateway's status frame) has its own absolute schedule ``t0 + phase + j * cycle_time``
(``GenMsgCycleTime``); the phases are staggered by one loop cycle per message so that they do not
all fall in the same cycle.  A message that is due is filled, encoded with the codec's fast path and
sent through :class:`gateway.bus.SafeSender` (never raises, never waits); a failed send is retried
in each of the next cycles (at most ``tx_retries`` times, with fresh values), then the message waits
for its next due time.

What fills a message depends on its kind (``TxSpec.kind``: ``"model"``, ``"operator"``,
``"status"``).  The kind is looked up once, when the loop starts (:meth:`TxSchedule.start`, from the
``fills`` table the gateway hands over: kind -> a factory that binds a fill function to one message);
per frame the schedule only calls ``state.fill(values, outputs, now_ns)``:

* :func:`model_fill`: model outputs through the mapping's slots (magnitude, scale/offset, clamped to
  the DBC range; NaN -> the DBC minimum: never send garbage);
* :func:`operator_fill`: the :class:`~gateway.interfaces.OperatorState` (the scenario's cab);
* :class:`StatusFill`: GATEWAY_STATUS: watchdog state, a counter, the model's gear and mode, fault
  flags that say what went wrong since the previous status frame, the longest cycle.

:meth:`TxSchedule.send_due` is called only in cycles where something is due or awaits a retry
(``next_check_ns``), so the other cycles cost one comparison.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from operator import attrgetter
from typing import Any

from gateway.bus import SafeSender, data_frame
from gateway.interfaces import NullRecorder, OperatorState, RecordSink, SendCounts
from gateway.mapping import TxSpec
from gateway.rx import RxState
from gateway.telemetry import Telemetry
from gateway.watchdog import HOLD, RELEASE, STARTING, STATUS_CODE, EcmWatchdog
from powertrain.signals import OUT

#: ``fill(values, outputs, now_ns)``: write the message's signal values (``values``, in the codec's
#: signal order) from the model ``outputs`` at send time ``now_ns`` (indexed only: a list, or the loop's
#: memoryview of the output array)
Fill = Callable[[list, list, int], None]
#: kind -> factory binding a fill function to one message
FillFactory = Callable[[TxSpec], Fill]

#: GATEWAY_STATUS.GatewayState while the gateway is stopping
STATE_STOPPING = 4
_NEVER = 1 << 62


def model_fill(spec: TxSpec) -> Fill:
    """Model outputs -> the message's signals (``spec.slots``)."""
    slots = spec.slots

    def fill(vals: list, out: Any, now: int) -> None:
        for vi, oi, scale, offset, use_abs, lo, hi in slots:
            v = out[oi]
            if use_abs and v < 0:
                v = -v
            v = v * scale + offset
            if v != v:            # NaN -> the DBC minimum (never send garbage)
                v = lo if lo > -math.inf else 0.0
            elif v < lo:
                v = lo
            elif v > hi:
                v = hi
            vals[vi] = v
    return fill


def operator_fill(spec: TxSpec, op: OperatorState, direction_values: Mapping[str, int]) -> Fill:
    """The operator's controls -> the operator message (the gateway plays the cab)."""
    dv = direction_values
    direction = spec.named.get("direction")
    # the other controls: read with one attrgetter call per frame (a tuple even for one control),
    # each with its value index and DBC range; the direction (a name) looked up in the DBC's values
    others = [(key, slot) for key, slot in spec.named.items() if key != "direction"]
    slots = tuple(slot for _key, slot in others)
    keys = [key for key, _slot in others]
    get: Callable[[OperatorState], tuple] = (attrgetter(*keys) if len(keys) > 1
                                             else (lambda o: (getattr(o, keys[0]),)) if keys else (lambda o: ()))

    def fill(vals: list, out: Any, now: int) -> None:
        v: float
        if direction is not None:
            vi, lo, hi = direction
            v = float(dv.get(op.direction, dv["N"]))
            vals[vi] = lo if v < lo else hi if v > hi else v
        for (vi, lo, hi), v in zip(slots, get(op)):
            if v < lo:
                v = lo
            elif v > hi:
                v = hi
            vals[vi] = v
    return fill


class StatusFill:
    """GATEWAY_STATUS (dbc/README.md).  ``GatewayFaultFlags``: bit 0 ECM timeout (HOLD/RELEASE, or
    still STARTING after a timeout), 1 RELEASE, 2 a rejected ECM frame, 3 a failed send or a failed
    recording (the record sink's ``failed``: records are being lost), 4 a missed cycle, 5 an error
    frame, 6 an unknown identifier (2-6: since the previous status frame), 7 bus-off seen.
    ``J1939Status`` (``j1939_flags``, from the gateway's J1939 node): bit 0 a node it plays cannot
    claim an address, bit 1 a node moved to another address."""

    def __init__(self, telemetry: Telemetry, watchdog: EcmWatchdog, sender: SendCounts,
                 rx: Iterable[RxState], *, j1939_flags: Callable[[], int] | None = None):
        self.tel = telemetry
        self.j1939_flags = j1939_flags
        self.wd = watchdog
        self.sender = sender
        self.rx = list(rx)
        self.counter = 0
        self.snapshot = (0, 0, 0, 0, 0)
        #: set by Gateway.stop(): the state code says "stopping"
        self.stopping = False

    def bind(self, spec: TxSpec) -> Fill:
        named = spec.named
        o_gear, o_mode, o_faults = OUT["gear"], OUT["trans_mode"], OUT["fault_flags"]
        # a recorder says whether its recording has failed (``failed``, optional in RecordSink):
        # looked up once here, read with each status frame
        sink = self.tel.sink

        def fill(vals: list, out: Any, now: int) -> None:
            tel = self.tel
            snap = self.snapshot
            rejected = sum(sum(r.rejected.values()) for r in self.rx)
            cur = (rejected, self.sender.failed, tel.missed, tel.error_frames, tel.unknown_total)
            flags = 0
            wd = self.wd.state
            if wd in (HOLD, RELEASE) or (wd == STARTING and self.wd.timeouts):
                flags |= 1
            if wd == RELEASE:
                flags |= 2
            if cur[0] > snap[0]:
                flags |= 4
            if cur[1] > snap[1] or sink.failed:
                flags |= 8
            if cur[2] > snap[2]:
                flags |= 16
            if cur[3] > snap[3]:
                flags |= 32
            if cur[4] > snap[4]:
                flags |= 64
            if tel.bus_off:                     # cleared when the controller restarts
                flags |= 128
            self.snapshot = cur
            self.counter = (self.counter + 1) & 0x0F
            items = {
                "state": STATUS_CODE[wd] if not self.stopping else STATE_STOPPING,
                "counter": self.counter,
                "trans_mode": out[o_mode],
                "gear": out[o_gear],
                "model_fault_flags": int(out[o_faults]) & 0xFF,
                "gateway_fault_flags": flags,
                "missed_cycles": tel.missed,
                "cycle_time_max_us": tel.cycle_max_since_status / 1000.0,
                "j1939_flags": self.j1939_flags() if self.j1939_flags is not None else 0,
            }
            tel.cycle_max_since_status = 0
            for key, (vi, lo, hi) in named.items():
                v = items.get(key)
                if v is None or v != v:
                    continue
                vals[vi] = lo if v < lo else hi if v > hi else v
        return fill


class TxState:
    """One outgoing message's schedule and counts."""

    __slots__ = ("spec", "name", "period_ns", "next_due", "values", "retry_left", "pending", "sent",
                 "failed", "msg_id", "is_ext", "speed", "fill", "encode", "fault")

    def __init__(self, spec: TxSpec, next_due: int, fill: Fill):
        self.spec = spec
        self.name = spec.mc.name
        self.period_ns = int(spec.period_ms * 1_000_000)
        self.next_due = next_due
        self.values = list(spec.template)
        self.retry_left = 0
        self.pending = False
        self.sent = 0
        self.failed = 0
        self.msg_id = spec.mc.frame_id
        self.is_ext = spec.mc.is_extended
        self.speed = spec.speed_frame
        self.fill = fill
        self.encode = spec.mc.encode_values
        #: the faults inserted into this message (gateway.faultinject.MessageFaults), None: none
        self.fault: Any = None


class TxSchedule:
    """The send schedule of one run (see the module docstring)."""

    def __init__(self, specs: Iterable[TxSpec], *, sender: SafeSender, telemetry: Telemetry,
                 fills: Mapping[str, FillFactory], period_ns: int, stagger: bool, retries: int,
                 channel_name: str, clock: Callable[[], int]):
        # message i starts i cycles after t0 (staggered phases); model messages by period and name,
        # then the operator and status messages (the caller's order)
        self.specs = list(specs)
        self.sender = sender
        self.tel = telemetry
        self.fills = dict(fills)
        self.period_ns = period_ns
        self.stagger = stagger
        self.retries = retries
        self.channel_name = channel_name
        self.clock = clock
        self.states: list[TxState] = []
        #: the earliest deadline at which send_due() has something to do
        self.next_check_ns = _NEVER
        self.sink: RecordSink = NullRecorder()
        self.wall_offset_ns = 0
        #: fault insertion (gateway.faultinject.FaultUnit), bound to the messages at start; None: none
        self.faults: Any = None
        #: the states that have a fault bound (delayed frames are released from these)
        self.faulted: list[TxState] = []

    def start(self, t0: int, sink: RecordSink, wall_offset_ns: int) -> None:
        """Phases from ``t0``; each message's fill function bound by its kind."""
        self.sink = sink
        self.wall_offset_ns = wall_offset_ns
        self.states = []
        for i, spec in enumerate(self.specs):
            phase = (i % max(1, int(spec.period_ms * 1e6 // self.period_ns))) if self.stagger else 0
            self.states.append(TxState(spec, t0 + phase * self.period_ns, self.fills[spec.kind](spec)))
        self.faulted = []
        if self.faults:
            self.faults.bind(t0, self.states, self.tel.event)
            self.faulted = [st for st in self.states if st.fault is not None]
        self.next_check_ns = min((st.next_due for st in self.states), default=_NEVER)

    def send_due(self, deadline: int, out: Any) -> None:
        """Send every message due at ``deadline`` (or awaiting a retry); ``out``: the model's outputs as
        plain floats by index (the loop's memoryview of the output array, or a list; the fills and the
        fault insertion only index it, during this call)."""
        retries = self.retries
        tel = self.tel
        send = self.sender.send
        frame = self.sink.frame
        bus = self.channel_name
        ts = (deadline + self.wall_offset_ns) / 1e9
        nxt = _NEVER
        for st in self.states:
            due = deadline >= st.next_due
            if due or st.pending:
                if due:
                    st.next_due += st.period_ns
                    if st.next_due <= deadline:       # we were late by more than a period: skip
                        st.next_due = deadline + st.period_ns
                    st.retry_left = retries
                else:
                    tel.tx_retries += 1
                vals = st.values
                st.fill(vals, out, deadline)
                fault = st.fault
                if fault is None:
                    data = st.encode(vals)
                else:                     # fault insertion: after the fill, before the send
                    data = fault.frame(vals, out, deadline)
                    if data is None:      # dropped, or held back (delay): nothing to send or retry now
                        st.pending = False
                        if st.next_due < nxt:
                            nxt = st.next_due
                        continue
                msg = data_frame(ts, st.msg_id, st.is_ext, data)
                if send(msg):
                    st.sent += 1
                    st.pending = False
                    frame(msg, direction="tx", bus=bus)
                    if st.speed and tel.await_speed:
                        t = self.clock()
                        add = tel.sol_to_speed.add
                        for arr in tel.await_speed:
                            add(t - arr)
                        tel.await_speed.clear()
                else:
                    st.failed += 1
                    if st.retry_left > 0:
                        st.retry_left -= 1
                        st.pending = True
                    else:
                        if st.pending:
                            tel.tx_gave_up += 1
                        st.pending = False
            nd = deadline + 1 if st.pending else st.next_due
            if nd < nxt:
                nxt = nd
        if self.faulted:
            nxt = self._release_delayed(deadline, ts, nxt)
        self.next_check_ns = nxt

    def _release_delayed(self, deadline: int, ts: float, nxt: int) -> int:
        """Send the delayed frames (fault insertion) due by ``deadline``; the next check time."""
        for st in self.faulted:
            f = st.fault
            if f.next_release_ns <= deadline:
                for data in f.release(deadline):
                    msg = data_frame(ts, st.msg_id, st.is_ext, data)
                    if self.sender.send(msg):
                        st.sent += 1
                        self.sink.frame(msg, direction="tx", bus=self.channel_name)
                    else:
                        st.failed += 1
            if f.next_release_ns < nxt:
                nxt = f.next_release_ns
        return nxt
