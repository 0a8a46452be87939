"""Lock-step simulated time: the gateway, the ECM emulator and the bench's TC1 requester on one bus,
as fast as the machine allows and deterministic.

:class:`SimBench` wires the real parts (:class:`gateway.loop.Gateway` with its receive path, send
schedule, fault insertion, watchdog and telemetry; :class:`gateway.ecm.EcmEmulator`;
:class:`~gateway.campaign.operator.Tc1Requester`) to a shared simulated clock.  Time advances in
steps of one loop period ``P``; in step ``k`` (``t = t0 + k P``) the gateway's cycle runs, then, at
``t + P/2``, the requester and the emulator are polled: the schedule of the back-to-back harness
(tests/back2back/conftest.py).  Two engines, the same results:

* ``mode="cycle"``: every step is a full gateway cycle and every half step polls the peers (the
  reference);
* ``mode="event"`` (default): a full cycle runs only in steps where something can happen -- a frame
  is waiting for the gateway, a message is due (``TxSchedule.next_check_ns``, including frames a
  ``delay`` fault holds back), the watchdog's ``quiet_until_ns`` has passed, a statistics record or
  an operator event is due -- and the peers are polled only at half steps where a frame waits for
  them or their own next action (``EcmEmulator.next_action_ns``, the requester's next TC1) is due.
  In between, the model runs in C over the input series (``Model.run``: pedals from the scenario's
  timelines, everything else as the last cycle left it), and the cycle's per-step bookkeeping
  (model gear changes, peak accelerations, the recorded state grid, the cycle count) is done on the
  block of outputs.  ``tests/test_campaign_simtime.py`` runs both engines on the same cases and
  asserts identical model outputs at every step, identical frames (time, identifier, bytes) in
  both directions and identical events.

The frames go over :class:`~gateway.campaign.lockstep_bus.LockstepBus` by default (python-can's
``virtual`` bus works too, ``bus_factory``: about 20 us per frame instead of 0.4 us).
"""
from __future__ import annotations

import bisect
import itertools
from collections.abc import Callable, Iterable
from typing import Any

import can
import numpy as np

from gateway.campaign.capture import CaptureSink
from gateway.campaign.lockstep_bus import LockstepBus
from gateway.campaign.operator import CaseOperator, Tc1Requester, bind_j1939_requests
from gateway.ecm import EcmEmulator, FaultPlan, ShiftConfig
from gateway.ecm.diagnostics import DiagConfig
from gateway.interfaces import float_view
from gateway.loop import Gateway, GatewayConfig
from powertrain.signals import IN, OUT

#: the simulated clock's origin (CLOCK_MONOTONIC-like ns) and its fixed offset to epoch time, so a
#: simulated run's frame timestamps and recording are the same every time (epoch 2024-01-01)
SIM_T0_NS = 1_000_000_000_000
SIM_EPOCH_NS = 1_704_067_200 * 1_000_000_000
SIM_WALL_OFFSET_NS = SIM_EPOCH_NS - SIM_T0_NS

_channels = itertools.count()
_OP_INPUTS = {"accel_pct": IN["accel_pedal_pct"], "parking_brake": IN["parking_brake"],
              "implement_torque_Nm": IN["implement_torque_Nm"], "grade_pct": IN["grade_pct"]}


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


class SimBench:
    """Gateway + emulator (+ TC1 requester) in simulated time.  See the module docstring."""

    def __init__(self, mapping, model, operator: CaseOperator, *, sink: CaptureSink | None = None,
                 faults=None, shift_config: ShiftConfig | None = None, ecm_faults: Iterable = (),
                 diagnostics: DiagConfig | None = None, rate_hz: float = 1000.0,
                 bus_factory: Callable[[str], can.BusABC] = LockstepBus, channel: str | None = None,
                 t0_ns: int = SIM_T0_NS, wall_offset_ns: int = SIM_WALL_OFFSET_NS):
        self.mapping = mapping
        self.model = model
        self.operator = operator
        self.rate_hz = float(rate_hz)
        self.period = int(round(1e9 / self.rate_hz))
        self.wall_offset_ns = wall_offset_ns
        self.t: int = t0_ns
        self.sink = sink if sink is not None else CaptureSink(now_ns=lambda: self.t + wall_offset_ns)
        channel = channel or f"loaderhil-sim-{next(_channels)}"
        self.gw_bus = bus_factory(channel)
        self.emu_bus = bus_factory(channel)
        self.t = t0_ns
        clock = self._clock
        self.gw = Gateway(self.gw_bus, model, mapping, operator=operator, recorder=self.sink, clock=clock,
                          config=GatewayConfig(rate_hz=self.rate_hz, realtime=False, channel_name="sim",
                                               wall_offset_ns=wall_offset_ns))
        self.gw.tx.faults = faults
        bind_j1939_requests(operator, self.gw)
        self.emu = EcmEmulator(self.emu_bus, mapping, shift_config, FaultPlan(list(ecm_faults)), clock=clock,
                               diagnostics=diagnostics, wall_offset_ns=wall_offset_ns)
        tc1 = mapping.codec.by_name.get("TC1")
        self.req = (Tc1Requester(self.gw_bus, tc1, operator, wall_offset_ns=wall_offset_ns)
                    if tc1 is not None and operator.req_times else None)
        #: per step of the run: the operator columns' sample index and whether a column moved (_prepare)
        self._idx: list[int] = []
        self._chg: list[bool] = []
        #: the model's input and output arrays as memoryviews (the C core writes the same buffers)
        self._inp_view = float_view(model.inputs)
        self._out_view = float_view(model.outputs)
        self.t0 = self._start(t0_ns)
        self.k = 0
        self.full_cycles = 0
        self.peer_polls = 0

    def _clock(self) -> int:
        return self.t

    def _start(self, t0_ns: int) -> int:
        t0 = self.gw.start(t0_ns)         # its log-time base is the simulated clock's (GatewayConfig.wall_offset_ns)
        self.emu.start(t0)
        if self.req is not None:
            self.req.start(t0)
        # the operator's input columns as arrays (the batches' inputs)
        cols = self.operator.columns
        self._cols = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}
        self._n_col = len(next(iter(cols.values()))) if cols else 0
        self._col_lists = [(i_in, cols[key]) for key, i_in in _OP_INPUTS.items() if key in cols]
        self._service = cols.get("service_brake_pct")
        self._op_steps = self.operator.event_steps()
        return t0

    # ------------------------------------------------------------------------------------------
    def close(self) -> None:
        for b in (self.gw_bus, self.emu_bus):
            b.shutdown()
        # the per-step lists (a case's steps each): freed now, not left for the cyclic collector to
        # traverse element by element with the rest of the bench
        self._idx, self._chg = [], []

    def summary(self) -> dict:
        s = self.gw.summary()
        s["ecm"] = self.emu.summary()
        s["operator_events"] = [list(e) for e in self.operator.applied]
        s["j1939_requests"] = self.operator.j1939_applied
        s["tc1_sent"] = self.req.sent if self.req is not None else 0
        s["engine"] = {"full_cycles": self.full_cycles, "steps": self.k, "peer_polls": self.peer_polls}
        return s

    def run(self, duration_s: float, mode: str = "event") -> None:
        """Advance by ``duration_s`` with the engine named ``mode`` (:data:`ENGINES`)."""
        engine = ENGINES.get(mode)
        if engine is None:
            raise ValueError(f"mode must be one of {sorted(ENGINES)}, not {mode!r}")
        engine(self, int(round(duration_s * self.rate_hz)))

    # ------------------------------------------------------------------------------------------
    def _peers(self, half: int) -> None:
        self.t = half
        if self.req is not None:
            self.req.poll(half)
        self.emu.poll(half)
        self.peer_polls += 1

    def _full(self, k: int) -> None:
        d = self.t0 + k * self.period
        self.t = d
        self.gw.cycle(d, d, k)
        self.gw.cycles += 1
        self.full_cycles += 1

    def _run_cycles(self, n: int) -> None:
        half = self.period // 2
        for k in range(self.k, n):
            self._full(k)
            self._peers(self.t0 + k * self.period + half)
        self.k = n

    def _prepare(self, n: int) -> None:
        """Per step ``k < n``: the operator columns' sample index (``ScenarioOperator.sample``'s) and
        whether any column's value differs from step ``k - 1`` (else a light step leaves the inputs as
        the previous step, full or light, wrote them)."""
        if not self._n_col:
            self._idx, self._chg = [], [False] * n
            return
        ks = np.arange(n, dtype=np.int64)
        idx = ((ks * self.period) / 1e9 * self.rate_hz + 0.5).astype(np.int64)
        np.minimum(idx, self._n_col - 1, out=idx)
        vals = np.stack([self._cols[k][idx] for k in sorted(self._cols)])
        chg = np.empty(n, dtype=bool)
        chg[:1] = True
        chg[1:] = np.any(vals[:, 1:] != vals[:, :-1], axis=0)
        self._idx, self._chg = idx.tolist(), chg.tolist()

    def _run_events(self, n: int) -> None:
        gw, emu, req = self.gw, self.emu, self.req
        tel = gw.telemetry
        cycle = gw.cycle
        t0, P = self.t0, self.period
        half = P // 2
        gw_q = _waiting(self.gw_bus)          # truthy while frames wait for the gateway
        emu_q = _waiting(self.emu_bus)
        emu_poll, emu_next = emu.poll, emu.next_action_ns
        op_steps = self._op_steps
        n_ops = len(op_steps)
        i_op = bisect.bisect_left(op_steps, self.k)
        tx, wd = gw.tx, gw.wd
        min_batch = self.min_batch
        self._prepare(n)
        k = self.k
        while k < n:
            d = t0 + k * P
            while i_op < n_ops and op_steps[i_op] < k:
                i_op += 1
            next_op = op_steps[i_op] if i_op < n_ops else n
            if (next_op == k or d >= tx.next_check_ns or gw_q or d > wd.quiet_until_ns
                    or d >= gw._next_stats_ns):
                # a full gateway cycle (SimBench._full, inlined)
                self.t = d
                cycle(d, d, k)
                tel.cycles += 1
                self.full_cycles += 1
                h = d + half
                if emu_q or emu_next() <= h or (req is not None and req.next_due_ns <= h):
                    self.t = h                    # the peers (SimBench._peers, inlined)
                    if req is not None and req.next_due_ns <= h:     # (else its poll does nothing)
                        req.poll(h)
                    emu_poll(h)
                    self.peer_polls += 1
                k += 1
                continue
            # the next step that needs a full cycle, and the next half step with a peer action
            k_full = min(n, next_op, _ceil_div(tx.next_check_ns - t0, P), _ceil_div(gw._next_stats_ns - t0, P),
                         max(k, (wd.quiet_until_ns - t0) // P + 1))
            a = emu_next()
            if req is not None and req.next_due_ns < a:
                a = req.next_due_ns
            k_peer = max(k, _ceil_div(a - t0 - half, P))
            last = min(k_full - 1, k_peer, n - 1)
            if last + 1 - k >= min_batch:
                self._batch(k, last + 1)
            else:
                self._light(k, last + 1)
            if last == k_peer:
                self._peers(t0 + last * P + half)
            k = last + 1
        self.k = n

    #: runs of fewer light steps than this are stepped one by one (numpy's per-call cost)
    min_batch = 12

    def _light(self, k1: int, k2: int) -> None:
        """Steps k1 .. k2-1 one by one, no frames in between: the cycle without the bus."""
        gw = self.gw
        tel = gw.telemetry
        model = self.model
        out = model.outputs
        # the same buffers through memoryviews: a plain float read or write costs half a numpy
        # scalar's, and the per-step reads and compares below are most of a light step
        inp, out_v = self._inp_view, self._out_view
        step = model.step
        t0, P = self.t0, self.period
        chg, idx = self._chg, self._idx
        lists = self._col_lists
        op = gw.op
        left = op.left_brake_pct
        i_brake = IN["brake_pedal_pct"]
        service = self._service
        o_gear, o_acc = OUT["gear"], OUT["accel_fore_aft_mps2"]
        sink = self.sink
        state = sink.state
        off = self.wall_offset_ns
        last_gear = tel.last_gear
        peak_acc, peak_dec = tel.peak_acc, tel.peak_dec
        for k in range(k1, k2):
            if chg[k]:                           # an operator column moved: this step's inputs
                i = idx[k]
                for i_in, col in lists:
                    inp[i_in] = col[i]
                sv = service[i] if service is not None else op.service_brake_pct
                inp[i_brake] = sv if sv > left else left
            step()
            g = out_v[o_gear]
            if g != last_gear:
                last_gear = g
                tel.gears_seen.append((round(k * P / 1e9, 3), int(g)))
            acc = out_v[o_acc]
            if acc > peak_acc:
                peak_acc = float(acc)
            elif acc < peak_dec:
                peak_dec = float(acc)
            t = t0 + k * P + off
            if t >= sink.next_state_ns:
                state(t, out)
        tel.last_gear = last_gear
        tel.peak_acc, tel.peak_dec = peak_acc, peak_dec
        tel.cycles += k2 - k1

    def _batch(self, k1: int, k2: int) -> None:
        """Steps k1 .. k2-1 in C, no frames in between."""
        m = k2 - k1
        gw = self.gw
        model = self.model
        t0, P = self.t0, self.period
        U = np.empty((m, len(model.inputs)))
        U[:] = model.inputs
        cols = self._cols
        if cols:
            ks = np.arange(k1, k2, dtype=np.int64)
            t_s = ((t0 + ks * P) - t0) / 1e9
            idx = (t_s * self.rate_hz + 0.5).astype(np.int64)      # ScenarioOperator.sample's index
            np.minimum(idx, self._n_col - 1, out=idx)
            for key, i_in in _OP_INPUTS.items():
                col = cols.get(key)
                if col is not None:
                    U[:, i_in] = col[idx]
            op = gw.op
            service = cols["service_brake_pct"][idx] if "service_brake_pct" in cols else \
                np.full(m, float(op.service_brake_pct))
            left = float(op.left_brake_pct)
            U[:, IN["brake_pedal_pct"]] = np.where(service > left, service, left)
        out = model.run(U)
        model.inputs[:] = U[-1]
        model.outputs[:] = out[-1]
        # the cycle's per-step bookkeeping, on the block
        tel = gw.telemetry
        gear = out[:, OUT["gear"]]
        last = tel.last_gear
        changes = np.flatnonzero(gear[1:] != gear[:-1]) + 1
        if last is None or gear[0] != last:
            changes = np.concatenate([[0], changes])
        for j in changes:
            g = gear[j]
            tel.gears_seen.append((round(((t0 + (k1 + int(j)) * P) - t0) / 1e9, 3), int(g)))
        tel.last_gear = gear[-1]
        acc = out[:, OUT["accel_fore_aft_mps2"]]
        hi, lo = float(acc.max()), float(acc.min())
        if hi > tel.peak_acc:
            tel.peak_acc = hi
        if lo < tel.peak_dec:
            tel.peak_dec = lo
        self.sink.state_block(t0 + k1 * P + self.wall_offset_ns, P, out)
        gw.cycles += m


#: the engines by name: one full cycle per step (the reference), and the event-driven one
ENGINES: dict[str, Callable[[SimBench, int], None]] = {"cycle": SimBench._run_cycles,
                                                       "event": SimBench._run_events}


class _Pending:
    """Truthy while frames wait on a bus that counts them with ``pending()``; always, on one that cannot."""

    __slots__ = ("pending",)

    def __init__(self, bus: Any):
        self.pending = getattr(bus, "pending", None)

    def __bool__(self) -> bool:
        return self.pending is None or self.pending() > 0


def _waiting(bus: Any) -> Any:
    """The lock-step bus's own queue (a deque: truthy while it holds frames), else a :class:`_Pending`."""
    return bus.queue if isinstance(bus, LockstepBus) else _Pending(bus)


__all__ = ["ENGINES", "SimBench", "SIM_T0_NS", "SIM_WALL_OFFSET_NS"]
