"""The cab and the bench's gear request for one campaign case.

:class:`CaseOperator` is the loop's :class:`~gateway.interfaces.OperatorSource`: the scenario's pedals
and operator events through :class:`gateway.scenario_input.ScenarioOperator`, plus the case's
requested-gear timeline (``requested_gear`` in a campaign file), which :class:`Tc1Requester` sends
to the ECM as J1939 TC1 (PGN 256, SPN 525 Transmission Requested Gear; dbc/README.md, "Optional:
TC1").  The requester is a :class:`~gateway.interfaces.Peer` polled after each cycle; while no gear is
requested it sends nothing, and the ECM goes back to its lever and buttons.

The case's J1939 requests (``[[case.j1939_request]]``: a Request for DM2, DM11, ... to the ECM) are
operator steps too: :meth:`CaseOperator.sample` sends each in the cycle of its time through the
callable the runner binds (:meth:`bind_j1939`, the gateway's J1939 node) and notes it in
:attr:`CaseOperator.j1939_applied` (the event reference ``request:DM2`` of the expectations).

Both tell the simulated-time engine when they next do something (:meth:`CaseOperator.event_steps`,
:attr:`Tc1Requester.next_due_ns`), so it can step the model in C between those times.
"""
from __future__ import annotations

import bisect
from collections.abc import Callable, Sequence

import can
import numpy as np

from gateway.bus import SafeSender, data_frame
from gateway.interfaces import OperatorState
from gateway.scenario_input import ScenarioOperator

#: TC1's cycle time while a request stands (J1939-71: 50 ms)
TC1_PERIOD_NS = 50_000_000


class CaseOperator:
    """``sample(t_s, op)``; ``requested_gear_at(t_s)`` -> signed gear or None."""

    def __init__(self, scenario, rate_hz: float, requests: Sequence[tuple[float, int | None]] = (),
                 j1939_requests: Sequence = ()):
        self.scenario = scenario
        #: [[case.j1939_request]] steps (schema.J1939Request: time_s, pgn, label, to), in time order
        self.j_requests = list(j1939_requests)
        self._ji = 0
        #: ``send(pgn, to) -> (sent, destination address)``, bound by the runner (None: no J1939 node)
        self.j1939_send: Callable[[int, str | int], tuple[bool, int | None]] | None = None
        #: the requests made: ``[t_s, label, destination address, sent]``
        self.j1939_applied: list[list] = []
        self.rate_hz = float(rate_hz)
        self.inner = ScenarioOperator(scenario, rate_hz=rate_hz)
        self.duration_s = self.inner.duration_s
        self.req_times = [float(t) for t, _ in requests]
        self.req_gears = [g for _, g in requests]
        # sample()'s shortcut: for each sample index, the last index at which a column's value changed
        cols = list(self.inner.columns.values())
        n = self.inner.n
        if cols and n > 1:
            a = np.asarray(cols, dtype=np.float64)          # (columns, samples); NaN != NaN, as in Python
            changed = np.concatenate([[True], np.any(a[:, 1:] != a[:, :-1], axis=0)])
            last = np.maximum.accumulate(np.where(changed, np.arange(n), 0)).tolist()
        else:
            last = [0] * n
        self._last_change = last
        self._k = -1                     # the sample index the controls were last set from
        self._ev_i = 0                   # the next operator event (ScenarioOperator applies them in order)

    @property
    def applied(self):
        return self.inner.applied

    @property
    def columns(self) -> dict[str, list]:
        return self.inner.columns

    def bind_j1939(self, send: Callable[[int, str | int], tuple[bool, int | None]] | None) -> None:
        """The gateway's J1939 node sends the case's requests (``GatewayJ1939.request``, bound to its clock)."""
        self.j1939_send = send
        self._ji = 0
        self.j1939_applied = []

    def _fire_requests(self, t_s: float) -> None:
        jr = self.j_requests
        while self._ji < len(jr) and jr[self._ji].time_s <= t_s + 1e-9:
            q = jr[self._ji]
            self._ji += 1
            sent, da = self.j1939_send(q.pgn, q.to) if self.j1939_send is not None else (False, None)
            self.j1939_applied.append([round(t_s, 6), q.label, da, sent])

    def sample(self, t_s: float, op: OperatorState) -> None:
        """``ScenarioOperator.sample``, skipped when it would change nothing: no operator event is due
        and no scenario column moved since the last sample (nothing else writes these controls while a
        scenario drives them).  A J1939 request that is due is sent first."""
        if self._ji < len(self.j_requests) and self.j_requests[self._ji].time_s <= t_s + 1e-9:
            self._fire_requests(t_s)
        inner = self.inner
        k = int(t_s * inner.rate_hz + 0.5)
        k = 0 if k < 0 else (inner.n - 1 if k >= inner.n else k)
        ev = inner.events
        i = self._ev_i
        due = i < len(ev) and ev[i][0] <= t_s + 1e-9
        if not due and self._k >= 0 and self._last_change[k] <= self._k and k >= self._k:
            return
        inner.sample(t_s, op)
        while i < len(ev) and ev[i][0] <= t_s + 1e-9:
            i += 1
        self._ev_i = i
        self._k = k

    def requested_gear_at(self, t_s: float) -> int | None:
        i = bisect.bisect_right(self.req_times, t_s + 1e-9) - 1
        return self.req_gears[i] if i >= 0 else None

    def event_steps(self) -> list[int]:
        """The cycle indices at which an operator event is applied (sample() changes the controls)."""
        steps = set()
        times = [t for t, _name, _v in self.inner.events] + [q.time_s for q in self.j_requests]
        for t_ev in times:
            k = max(0, int(t_ev * self.rate_hz) - 1)
            while k / self.rate_hz + 1e-9 < t_ev:
                k += 1
            steps.add(k)
        return sorted(steps)


def bind_j1939_requests(op: CaseOperator, gw) -> None:
    """The case's ``[[case.j1939_request]]`` steps go out through the gateway's J1939 node, at the
    gateway's clock (simulated or real)."""
    j = gw.j1939
    if j is None:
        op.bind_j1939(None)
        return
    clock = gw.clock
    op.bind_j1939(lambda pgn, to: j.request(pgn, clock(), to))


class Tc1Requester:
    """Sends TC1 every 50 ms while the case requests a gear (a :class:`~gateway.interfaces.Peer`)."""

    def __init__(self, bus: can.BusABC, codec, operator: CaseOperator, *, wall_offset_ns: int = 0):
        self.mc = codec
        self.operator = operator
        self.sender = SafeSender(bus)
        self.names = codec.signal_names
        self.values = [0.0] * len(self.names)
        # J1939: what the bench does not request is "not available" (all ones); the requests are 0
        for i, s in enumerate(codec.signals):
            self.values[i] = min(((1 << s.length) - 1) * s.conversion.scale + s.conversion.offset,
                                 s.maximum if s.maximum is not None else float("inf"))
        for name in ("TransGearShiftInhibitRequest", "TransTorqueConverterLockupDisableRequest",
                     "DisengageDrivelineRequest", "TransReverseGearShiftInhibitRequest"):
            if name in self.names:
                self.values[self.names.index(name)] = 0
        self.i_gear = self.names.index("TransRequestedGear")
        self.t0: int | None = None
        self.next_due_ns = 0
        self.sent = 0
        self.wall_offset_ns = wall_offset_ns

    def start(self, t0_ns: int) -> None:
        self.t0 = t0_ns
        self.next_due_ns = t0_ns

    def poll(self, now_ns: int) -> None:
        if self.t0 is None:
            self.start(now_ns)
        if now_ns < self.next_due_ns:
            return
        self.next_due_ns += TC1_PERIOD_NS
        if self.next_due_ns <= now_ns:
            self.next_due_ns = now_ns + TC1_PERIOD_NS
        t0 = self.t0 if self.t0 is not None else now_ns
        g = self.operator.requested_gear_at((now_ns - t0) / 1e9)
        if g is None:
            return
        self.values[self.i_gear] = g
        msg = data_frame((now_ns + self.wall_offset_ns) / 1e9, self.mc.frame_id, self.mc.is_extended,
                         self.mc.encode_values(self.values))
        if self.sender.send(msg):
            self.sent += 1
