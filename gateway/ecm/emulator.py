"""The ECM emulator's bus side: reads operator controls and speed frames, runs
:class:`~gateway.ecm.shift_logic.ShiftLogic`, publishes the solenoid frames and ETC2.

It is driven by the same mapping file as the gateway, read the other way round: the gateway's ECM
messages (``[[ecm_messages]]``) are what it sends (with alive counter and checksum: each message is
sealed by the ``seal`` function its checksum algorithm bound when the mapping loaded, the same
registry entry whose ``check`` the gateway validates with, :mod:`gateway.checksums`), the gateway's
outgoing speed frames and ``[operator]`` message are what it reads.

Two ways to run it:

* in-process on the virtual bus: ``EcmEmulator(bus, mapping)``, ``start(t0)``, then ``poll(now_ns)``
  from the host loop (the gateway calls it after each cycle's work: no second thread, no GIL
  contention inside a cycle);
* in its own process (``loaderhil emulate-ecm``): :meth:`run` polls on its own absolute grid
  (1 ms by default; rate and wake strategy: :mod:`gateway.ecm.runner`).

Faults on demand: :class:`~gateway.ecm.faults.FaultPlan`.

Sensor diagnostics and fault reactions (:mod:`gateway.ecm.diagnostics`): the speed frames' age and
"not available" values and the turbine / output speed plausibility decide a limp mode ("hold" the
gear, or "neutral"), which the shift logic obeys.  Optional bench request: a J1939 TC1 frame
(PGN 256, SPN 525 Transmission Requested Gear, if the DBC has a ``TC1`` message) makes the emulator
go straight to the requested gear while TC1 frames keep arriving (``tc1_timeout_s``).
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from typing import Any

import can

from gateway import rt
from gateway.bus import SafeSender, data_frame, pending
from gateway.ecm.diagnostics import DiagConfig, SensorMonitor
from gateway.ecm.faults import FaultPlan
from gateway.ecm.j1939_node import EcmJ1939
from gateway.ecm.runner import EmulatorTiming, run_loop
from gateway.ecm.shift_logic import RATIOS, ShiftConfig, ShiftLogic
from gateway.mapping import RxSpec, SignalMapping, na_value
from gateway.memo import remember
from powertrain.gears import gear_name
from powertrain.signals import OUT

_TIEUP = (1, 1, 0, 0, 0, 1)     # both directional clutches + 1st: a tie-up

#: the ECM's reports in its frames, by the name a fill entry gives them: a getter of the ShiftLogic
_REPORTS: dict[str, Callable[[Any], float]] = {
    "selected_gear": lambda lg: lg.selected_gear,
    "current_gear": lambda lg: lg.current_gear,
    "shift_in_process": lambda lg: 1 if lg.shift_in_process else 0,
    "ratio": lambda lg: RATIOS.get(lg.current_gear, 0.0),
}


#: the most payloads a message keeps (then they are forgotten and found again)
PAYLOAD_MEMO = 1024


class _EcmMsg:
    __slots__ = ("mc", "spec", "period_ns", "next_due", "counter", "frame_no", "values", "fill",
                 "fill_lists", "fill_reports", "name", "sent", "seal", "corrupt", "reserved", "payloads")

    def __init__(self, spec: RxSpec, input_names: dict[int, str]):
        self.spec = spec
        self.mc = spec.mc
        self.name = spec.mc.name
        self.period_ns = int((spec.mc.cycle_time_ms or 10) * 1_000_000)
        self.next_due = 0
        self.counter = 0
        self.frame_no = 0
        self.sent = 0
        # J1939 "not available" defaults for signals the emulator does not drive
        self.values = [na_value(s) for s in spec.mc.signals]
        if spec.checksum_idx >= 0:
            self.values[spec.checksum_idx] = 0
        if spec.counter_idx >= 0:
            self.values[spec.counter_idx] = 0
        #: the message's checksum algorithm, bound when the mapping loaded (None: no checksum)
        self.seal = spec.seal
        #: the bad_checksum fault: (byte, bits) flipped in the checksum field (bits 0 and 2 of it)
        self.corrupt = (0, 0)
        if spec.checksum_idx >= 0:
            start = spec.mc.signals[spec.checksum_idx].start
            self.corrupt = (start // 8, 0x5 << (start % 8))
        # what fills each driven signal, bound here once (the send path does not look at names):
        # (value_index, source, index, scale, offset); source is a ShiftLogic list attribute
        # ("solenoids", "currents": element ``index``) or a getter of the logic (``index`` unused)
        fill = []
        for vi, mi, scale, offset in spec.slots:
            name = input_names.get(mi, "")
            if name.startswith("solenoid_current_"):
                fill.append((vi, "currents", int(name.split("_")[2]) - 1, scale, offset))
            elif name.startswith("solenoid_"):
                fill.append((vi, "solenoids", int(name.split("_")[1]) - 1, scale, offset))
        for key, vi in spec.reports.items():
            fill.append((vi, key, 0, 1.0, 0.0))
        names = spec.mc.signal_names
        if "ShiftInProcess" in names:
            fill.append((names.index("ShiftInProcess"), "shift_in_process", 0, 1.0, 0.0))
        if "TransActualGearRatio" in names:
            fill.append((names.index("TransActualGearRatio"), "ratio", 0, 1.0, 0.0))
        self.fill = tuple(fill)
        #: the same, bound: (value_index, element of the logic's solenoid list, scale, offset) per solenoid
        #: and current signal, and (value_index, getter(logic)) per report; values sent as the DBC value
        #: (the gateway computes model = dbc * scale + offset)
        self.fill_lists = tuple((vi, src, i, scale, offset) for vi, src, i, scale, offset in fill
                                if src in ("solenoids", "currents"))
        self.fill_reports = tuple((vi, _REPORTS[src]) for vi, src, _i, _s, _o in fill if src in _REPORTS)
        #: the bits no signal covers, as 1s (J1939: reserved bits are sent as 1; dbc/README.md)
        self.reserved = reserved_bits(spec.mc)
        #: values (a tuple) -> the sealed payload, for frames sent without a fault; None where equal
        #: values need not give equal bytes: an IEEE float signal (-0.0 == 0.0), a checksum over a
        #: counter that is not one of the values
        self.payloads: dict[tuple, bytes] | None = (
            {} if not any(s.is_float for s in spec.mc.signals) and (spec.seal is None or spec.counter_idx >= 0)
            else None)


class EcmEmulator:
    """A stand-in transmission ECM on a python-can bus (never opens the bus itself)."""

    #: a TC1 request stands this long after its last frame (5 frames of 50 ms)
    tc1_timeout_s = 0.25

    def __init__(self, bus: can.BusABC, mapping: SignalMapping, config: ShiftConfig | None = None,
                 faults: FaultPlan | None = None, *, cycle_ms: float | None = None,
                 clock: Callable[[], int] = rt.now_ns, recv_limit: int = 256,
                 diagnostics: DiagConfig | None = None, wall_offset_ns: int | None = None,
                 j1939: bool = True):
        self.bus = bus
        self.mapping = mapping
        self.logic = ShiftLogic(config)
        self.monitor = SensorMonitor(diagnostics)
        self.faults = faults or FaultPlan()
        self.clock = clock
        self.sender = SafeSender(bus)
        self.recv_limit = recv_limit
        self.msgs = [_EcmMsg(s, mapping.input_names) for s in mapping.rx.values() if s.kind == "ecm"]
        periods = [m.period_ns for m in self.msgs] or [10_000_000]
        self.cycle_ns = int(cycle_ms * 1e6) if cycle_ms else min(periods)
        # what to read: speed frames (by model output name) and the operator controls
        want = {"output_shaft_speed_rpm": "output_rpm", "engine_speed_rpm": "engine_rpm",
                "turbine_speed_rpm": "input_rpm", "accel_pedal_pct": "accel_pct"}
        self._reads: dict[int, list] = {}
        for t in mapping.tx:
            for vi, oi, scale, offset, _abs, _lo, hi in t.slots:
                key = want.get(_name_of(OUT, oi))
                if key:
                    # dbc = model * scale + offset  ->  model = (dbc - offset) / scale
                    self._reads.setdefault(t.mc.frame_id, []).append(
                        (t.mc, vi, key, key[:-4], scale, offset, hi))
        #: when each speed was last received (ns) and whether it said "not available"
        self._seen: dict[str, int] = {}
        self._na: dict[str, bool] = {"engine": False, "output": False, "input": False}
        tc1 = mapping.codec.by_name.get("TC1")
        self._tc1 = tc1
        self._tc1_id = tc1.frame_id if tc1 is not None else None
        self._tc1_gear = tc1.signal_names.index("TransRequestedGear") if tc1 is not None else -1
        self._tc1_last_ns: int | None = None
        self.requested_gear: int | None = None
        self._op = mapping.operator_rx
        self._op_id = self._op.mc.frame_id if self._op is not None else None
        self._dir_inv = {v: k for k, v in mapping.direction_values.items()}
        self.inputs: dict[str, Any] = {"direction": "N", "upshift": 0, "downshift": 0, "auto_mode": 0,
                       "neutralizer": 0, "left_brake_pct": 0.0, "accel_pct": 0.0,
                       "output_rpm": 0.0, "engine_rpm": 0.0, "input_rpm": 0.0}
        self.t0: int | None = None
        # frame timestamps on this clock's base (a simulated-time bench pins it)
        self._wall_offset_ns = wall_offset_ns if wall_offset_ns is not None else rt.clock_offset_ns()
        self._next_tick = 0
        #: the emulator as a J1939 node (claim 0x03, requests, DM1 from the diagnosis): j1939_node.py
        self.j1939 = EcmJ1939(self.sender.send, self.msgs, wall_offset_ns=self._wall_offset_ns) if j1939 else None
        self.rx_frames = 0
        self.rx_bad = 0
        self.ticks = 0
        self._stop = False

    # ------------------------------------------------------------------------------------------
    def start(self, t0_ns: int | None = None) -> None:
        self.t0 = t0 = t0_ns if t0_ns is not None else self.clock()
        self._next_tick = t0
        for i, m in enumerate(self.msgs):
            m.next_due = t0 + i * 1_000_000 + 500_000   # staggered, half a gateway cycle off
        self.logic.reset()
        self.monitor.reset()
        # a speed is judged once it has been received (a sensor not yet heard from is not "lost")
        self._seen = {"engine_rpm": -1, "output_rpm": -1, "input_rpm": -1}
        self._tc1_last_ns = None
        self.requested_gear = None
        if self.j1939 is not None:
            self.j1939.start(self.clock() if t0_ns is not None else t0, t0)

    def stop(self) -> None:
        self._stop = True

    def _drain(self, now_ns: int) -> None:
        inp = self.inputs
        seen = self._seen
        na = self._na
        for msg in pending(self.bus, self.recv_limit):
            if msg.is_error_frame:
                continue
            fid = msg.arbitration_id
            reads = self._reads.get(fid)
            if reads is not None:
                mc = reads[0][0]
                if len(msg.data) != mc.length:
                    self.rx_bad += 1
                    continue
                values = mc.decode_values(msg.data)
                for _mc, vi, key, short, scale, offset, hi in reads:
                    v = values[vi]
                    if key in seen:
                        seen[key] = now_ns
                        na[short] = v > hi                # J1939 "not available" / error: above the range
                        if v > hi:
                            continue                        # keep the last good value
                    inp[key] = (v - offset) / scale
                self.rx_frames += 1
            elif fid == self._tc1_id and self._tc1 is not None:
                if len(msg.data) != self._tc1.length:
                    self.rx_bad += 1
                    continue
                g = self._tc1.decode_values(msg.data)[self._tc1_gear]
                self._tc1_last_ns = now_ns
                # SPN 525: -125..125 a gear, 126 (raw 251) park = neutral, above: no request
                self.requested_gear = int(g) if -4 <= g <= 4 else (0 if g == 126 else None)
                self.rx_frames += 1
            elif fid == self._op_id and self._op is not None:
                mc = self._op.mc
                if len(msg.data) != mc.length:
                    self.rx_bad += 1
                    continue
                values = mc.decode_values(msg.data)
                if mc.check_range(values) is not None:
                    self.rx_bad += 1
                    continue
                for key, vi in self._op.operator.items():
                    if key == "direction":
                        inp["direction"] = self._dir_inv.get(int(values[vi]), "N")
                    elif key in inp:
                        inp[key] = values[vi]
                self.rx_frames += 1
            elif self.j1939 is not None:
                self.j1939.on_frame(msg, now_ns)

    def poll(self, now_ns: int) -> None:
        """Do whatever is due at ``now_ns``: read frames, tick the logic, send frames."""
        t0 = self.t0
        if t0 is None:
            self.start(now_ns)
            t0 = now_ns
        self._drain(now_ns)
        t_s = (now_ns - t0) / 1e9
        if now_ns >= self._next_tick:
            self._next_tick += self.cycle_ns
            if self._next_tick <= now_ns:
                self._next_tick = now_ns + self.cycle_ns
            inp = self.inputs
            logic = self.logic
            if self._tc1_last_ns is not None and now_ns - self._tc1_last_ns > self.tc1_timeout_s * 1e9:
                self.requested_gear = None
                self._tc1_last_ns = None
            seen = self._seen
            # seconds since each speed was last received (0 before its first frame: not yet judged)
            se, so, si = seen["engine_rpm"], seen["output_rpm"], seen["input_rpm"]
            logic.limp = self.monitor.update(
                t_s, ages={"engine": (now_ns - se) / 1e9 if se >= 0 else 0.0,
                           "output": (now_ns - so) / 1e9 if so >= 0 else 0.0,
                           "input": (now_ns - si) / 1e9 if si >= 0 else 0.0},
                na=self._na, engine_rpm=inp["engine_rpm"], output_rpm=inp["output_rpm"],
                input_rpm=inp["input_rpm"], ratio=RATIOS.get(logic.current_gear, 0.0),
                engaged=logic.current_gear != 0 and logic.selected_gear == logic.current_gear,
                shifting=logic.shift_in_process)
            logic.force(self._tieup_pattern() if self.faults.faults and self.faults.active("tieup", t_s) else None)
            logic.tick(t_s, direction=inp["direction"], upshift=inp["upshift"],
                       downshift=inp["downshift"], auto_mode=inp["auto_mode"],
                       neutralizer=inp["neutralizer"], left_brake_pct=inp["left_brake_pct"],
                       accel_pct=inp["accel_pct"], output_rpm=inp["output_rpm"],
                       requested_gear=self.requested_gear)
            self.ticks += 1
            if self.j1939 is not None:
                self.j1939.tick(now_ns, self.monitor.faulty, self.monitor.reaction)
        for m in self.msgs:
            if now_ns >= m.next_due:
                m.next_due += m.period_ns
                if m.next_due <= now_ns:
                    m.next_due = now_ns + m.period_ns
                self._send(m, t_s, now_ns)

    def next_action_ns(self) -> int:
        """The earliest time at which :meth:`poll` does more than drain the bus (a tick, a frame due)."""
        t = self._next_tick
        for m in self.msgs:
            if m.next_due < t:
                t = m.next_due
        return t

    def _tieup_pattern(self) -> tuple[int, ...]:
        p = list(_TIEUP)
        # keep the current speed clutch rather than 1st when one is on
        speed_on = [i for i in range(2, 6) if self.logic.solenoids[i]]
        if speed_on:
            p[5] = 0
            p[speed_on[0]] = 1
        return tuple(p)

    def _send(self, m: _EcmMsg, t_s: float, now_ns: int) -> None:
        plan = self.faults
        f = plan if plan.faults else None         # None: no fault planned, nothing to ask per frame
        fno = m.frame_no
        m.frame_no += 1
        if f is not None and (f.hit("silent", t_s, fno, m.name) or (
                m.name == "TRANS_SOLENOID_STATE" and f.hit("stop_solenoids", t_s, fno, m.name))):
            return
        logic = self.logic
        vals = m.values
        for vi, src, i, scale, offset in m.fill_lists:
            v = getattr(logic, src)[i]
            vals[vi] = (v - offset) / scale if scale != 1.0 or offset else v
        for vi, get in m.fill_reports:
            vals[vi] = get(logic)
        spec = m.spec
        oor = f is not None and f.hit("out_of_range", t_s, fno, m.name) and bool(m.fill)
        if oor:
            vi0 = m.fill[0][0]
            saved = vals[vi0]
            # all ones in the field = outside the DBC range of every ECM signal in this DBC
            sig = m.mc.signals[vi0]
            vals[vi0] = ((1 << sig.length) - 1) * sig.conversion.scale + sig.conversion.offset
        counter = m.counter
        if f is not None:
            if f.hit("repeat_counter", t_s, fno, m.name):
                counter = (m.counter - 1) & 0x0F if m.sent else m.counter
            elif f.hit("skip_counter", t_s, fno, m.name):
                counter = (m.counter + 1) & 0x0F
        if spec.counter_idx >= 0:
            vals[spec.counter_idx] = counter
        memo = m.payloads if f is None else None
        if memo is not None:
            # no fault: the payload is a function of the values alone, and they repeat (a solenoid
            # pattern or current holds for seconds, the counter cycles through 16): ~97 % of the frames
            # of a campaign are found here, for a tuple and a lookup instead of encode + seal
            key = tuple(vals)
            data = memo.get(key)
            if data is None:
                data = remember(memo, key, _payload(m, vals, counter), PAYLOAD_MEMO)
        else:
            data = _payload(m, vals, counter)
            if oor:
                vals[m.fill[0][0]] = saved
            if m.seal is not None and f is not None and f.hit("bad_checksum", t_s, fno, m.name):
                b = bytearray(data)
                byte, bits = m.corrupt
                b[byte] ^= bits
                data = bytes(b)
            if f is not None and f.hit("wrong_dlc", t_s, fno, m.name):
                data = data[:7]
        msg = data_frame((now_ns + self._wall_offset_ns) / 1e9, m.mc.frame_id, m.mc.is_extended, data)
        if self.sender.send(msg):
            m.sent += 1
        m.counter = (counter + 1) & 0x0F

    # ------------------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, poll_hz: float = 1000.0,
            strategy: str = "hybrid", spin_ns: int = 100_000) -> dict:
        """Own loop (own process): poll on an absolute grid until ``duration_s`` or :meth:`stop`
        (:func:`gateway.ecm.runner.run_loop`; the summary then has ``timing``)."""
        if threading.current_thread() is threading.main_thread():
            def _on_signal(signum: int, frame: object) -> None:     # (a def: mypyc mistypes a *args lambda)
                self.stop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, _on_signal)
        timing = EmulatorTiming(poll_hz, strategy, spin_ns / 1000)
        # its own process: the run starts once its address claim has settled (J1939-81: 250 ms)
        return run_loop(self, duration_s, timing, clock=self.clock, should_stop=lambda: self._stop,
                        start_delay_ns=self.start_delay_ns)

    @property
    def start_delay_ns(self) -> int:
        """How long after start the run begins in its own process: a J1939 node first lets its address
        claim settle (J1939-81: 250 ms), a plain emulator only waits one poll period."""
        return 250_000_000 if self.j1939 is not None else 0

    def summary(self) -> dict:
        lg = self.logic
        return {"ticks": self.ticks, "rx_frames": self.rx_frames, "rx_bad": self.rx_bad,
                "sent": {m.name: m.sent for m in self.msgs}, "send_errors": dict(self.sender.errors),
                "shifts": lg.shifts, "refused_downshifts": lg.refused_downshifts,
                "refused_shifts": lg.refused_shifts, "gear_requests": lg.requests,
                "diagnostics": [list(e) for e in self.monitor.events[:200]],
                "selected_gears": [[t, gear_name(g)] for t, g in lg.history[-200:]],
                "faults_applied": dict(self.faults.applied),
                **({"j1939": self.j1939.summary()} if self.j1939 is not None else {})}


def _payload(m: _EcmMsg, vals: list, counter: int) -> bytes:
    """The frame of ``m`` for ``vals`` (its counter ``counter`` among them): encoded, the reserved bits
    set, sealed (checksum) when the message has one."""
    data = m.mc.encode_values(vals)
    if m.reserved:
        n = len(data)
        data = (int.from_bytes(data, "little") | m.reserved).to_bytes(n, "little")
    seal = m.seal
    if seal is not None:
        data = seal(m.mc.frame_id, data, counter)
    return data


def reserved_bits(mc: Any) -> int:
    """The payload bits of ``mc`` that no signal covers, as a little-endian integer mask (``x`` of
    ``int.from_bytes(data, "little")``; the codec's bit conventions, gateway/codec.py)."""
    n = mc.length
    covered = 0
    for sig in mc.signals:
        if sig.byte_order == "little_endian":
            covered |= ((1 << sig.length) - 1) << sig.start
        else:                                   # Motorola: network bit number of the MSB, 0 = MSB of byte 0
            nb = 8 * (sig.start // 8) + 7 - sig.start % 8
            big = ((1 << sig.length) - 1) << (8 * n - nb - sig.length)
            covered |= int.from_bytes(big.to_bytes(n, "big"), "little")
    return ((1 << (8 * n)) - 1) & ~covered


def _name_of(index: dict, i: int) -> str:
    for k, v in index.items():
        if v == i:
            return k
    return ""


__all__ = ["EcmEmulator", "ShiftConfig", "FaultPlan"]
