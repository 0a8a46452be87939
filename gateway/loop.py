"""The gateway's real-time loop: ECM frames in, model step, speed frames out, on absolute deadlines.

``Gateway(bus, model, mapping, ...)`` takes an open ``can.BusABC`` and a model
(:class:`~gateway.interfaces.ModelLike`: ``inputs``/``outputs`` float64 arrays and ``step()``) and
never opens a bus itself (the cantools ``tester.py`` pattern): the caller owns the bus, so the same
class runs on ``virtual``, SocketCAN or a test double.  Its other collaborators (operator source,
record sink, peers, waiter) are the protocols of :mod:`gateway.interfaces`.

One cycle (:meth:`Gateway.cycle`), every ``1/rate_hz`` on ``t0 + k*period`` (CLOCK_MONOTONIC):

1. drain the received frames (:func:`gateway.bus.pending`, non-blocking, bounded per cycle in frames
   and in time, ``rx_budget_fraction`` of the period: a flood waits in the socket, counted as
   ``rx_budget_ended``; a ``recv()`` error ends the drain and is counted by exception type);
2. each frame through :meth:`gateway.rx.Receiver.on_frame`: validation (DLC, checksum, alive
   counter, DBC ranges); only valid ECM frames, and only while the watchdog is RUNNING, write model
   inputs;
3. advance the ECM watchdog (:mod:`gateway.watchdog`: fail-safe hold / release, recovery; only
   when its ``quiet_until_ns`` has passed);
4. operator inputs from the scenario (or the cab's frames) into the model;
5. ``model.step()`` (C);
6. send each outgoing message whose own cycle time is due (:class:`gateway.tx.TxSchedule`: phases
   staggered, fill functions bound at start, :class:`gateway.bus.SafeSender`: never raises, never
   waits; a failed send is retried in the next cycles with fresh data);
7. record (the sink decimates the model state), then poll in-process peers (the ECM emulator on the
   virtual bus) and update the statistics (:class:`gateway.telemetry.Telemetry`).

A cycle is *missed* when its work ends after the next cycle's deadline; the loop then skips ahead to
the next future deadline (``skipped_deadlines``) instead of running a burst of late cycles.

When the loop ends, the frames still queued that arrived before its end (the last drain ended at its
budget, or a backlog) are received after it, counted and recorded (``rx.drained_at_stop``), and the
kernel's count of frames dropped at the socket during the run is read (``rx.socket_drops``).

Everything the cycle calls is bound when the loop starts (:meth:`Gateway.start`); the cycle itself
only reads attributes and locals.
"""
from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import can

from gateway import rt
from gateway.bus import SafeSender, pending, socket_meminfo
from gateway.interfaces import (
    ModelLike,
    NullRecorder,
    OperatorSource,
    OperatorState,
    Peer,
    RecordSink,
    Waiter,
    float_view,
)
from gateway.j1939.hook import GatewayJ1939
from gateway.mapping import SignalMapping, TxSpec
from gateway.rx import Receiver
from gateway.stats import Histogram
from gateway.telemetry import MAX_LATE_CYCLES, MAX_MISSED_AT, Telemetry
from gateway.tx import Fill, StatusFill, TxSchedule, model_fill, operator_fill
from gateway.watchdog import EcmWatchdog
from powertrain.gears import gear_name
from powertrain.signals import FAULT_TIEUP, IN, OUT


@dataclass
class GatewayConfig:
    rate_hz: float = 1000.0
    max_rx_per_cycle: int = 256
    #: the drain stops when this fraction of the period is used (the rest waits in the socket for the
    #: next cycle): a flood cannot make the cycle's own work overrun
    rx_budget_fraction: float = 0.5
    strategy: str = "hybrid"               # gateway.rt.Waiter strategy
    spin_ns: int = rt.DEFAULT_SPIN_NS
    tx_retries: int = 3                    # retries of a failed send (next cycles), then wait for due
    stagger_tx: bool = True                # spread message phases over cycles
    cab_timeout_ms: float = 250.0          # operator controls from the bus: silence -> pedal released
    stats_interval_s: float = 1.0          # recorder stats period
    realtime: bool = True                  # SCHED_FIFO / affinity / mlockall when permitted
    fifo_priority: int | None = 50
    cpu: Any = "auto"
    channel_name: str = "can0"             # for the recorder's bus field
    max_events_per_reason: int = 20        # recorder events for rejected frames (then only counted)
    switch_interval_s: float | None = 50e-6  # GIL switch interval while a writer thread records
    gil_lead_ns: int = 300_000             # while a writer thread records, re-take the GIL this early
    j1939: bool = True                     # play J1939 nodes (gateway/data/j1939.toml): claims, requests, TP, DM1
    j1939_config: Any = None               # a gateway.j1939.config.J1939Config (None: the shipped data file)
    j1939_claim_wait_ms: float = 250.0     # J1939-81: no traffic from a claimed address before this
    #: the log-time base (ns to add to the loop's clock): None measures it against the sink's clock at start;
    #: a simulated clock gives its own (every log time is then as deterministic as the clock)
    wall_offset_ns: int | None = None


class Gateway:
    """The HIL gateway loop.  See the module docstring."""

    def __init__(self, bus: can.BusABC, model: ModelLike, mapping: SignalMapping, *,
                 operator: OperatorSource | None = None, config: GatewayConfig | None = None,
                 recorder: RecordSink | None = None, peers: Iterable[Peer] = (),
                 clock: Callable[[], int] = rt.now_ns):
        self.bus = bus
        self.model = model
        self.mapping = mapping
        self.config = cfg = config or GatewayConfig()
        self.recorder: RecordSink = recorder if recorder is not None else NullRecorder()
        self.peers = list(peers)
        self.clock = clock
        self.period_ns = int(round(1e9 / cfg.rate_hz))
        self._rx_budget_ns = int(self.period_ns * cfg.rx_budget_fraction)
        self.operator_source = operator            # None: the controls come from the cab's frames
        self.op = OperatorState()
        self.sender = SafeSender(bus)
        self._i_accel = IN["accel_pedal_pct"]
        self._i_brake = IN["brake_pedal_pct"]
        self._i_park = IN["parking_brake"]
        self._i_impl = IN.get("implement_torque_Nm")
        self._i_grade = IN.get("grade_pct")
        self._o_gear = OUT["gear"]
        self._o_acc = OUT["accel_fore_aft_mps2"]
        self._o_faults = OUT["fault_flags"]
        self.cab_mode = operator is None and mapping.operator_rx is not None
        self._cab_timeout_ns = cfg.cab_timeout_ms * 1e6

        self.wd = EcmWatchdog(mapping.watchdog_timeout_ms * 1e6, mapping.watchdog_hold_ms * 1e6,
                              mapping.recover_frames)
        self.telemetry = tel = Telemetry(self.recorder)
        self._wall_offset_ns = tel.wall_offset_ns = rt.clock_offset_ns()
        self.rx = Receiver(mapping, watchdog=self.wd, telemetry=tel, op=self.op, cab_mode=self.cab_mode,
                           solenoid_inputs={i for n, i in IN.items() if n.startswith("solenoid_")},
                           channel_name=cfg.channel_name, max_events_per_reason=cfg.max_events_per_reason,
                           clock=clock)
        self.j1939 = (GatewayJ1939(mapping, cfg.j1939_config, claim_wait_ms=cfg.j1939_claim_wait_ms,
                                   channel_name=cfg.channel_name, event=tel.event,
                                   wall_offset=lambda: tel.wall_offset_ns) if cfg.j1939 else None)
        if self.j1939 is not None:
            self.rx.j1939, self.rx.pgn_lookup = self.j1939.on_frame, self.j1939.lookup
        # the send schedule: model messages by period and name, then the cab's and the status message
        self._status = StatusFill(tel, self.wd, self.sender, self.rx.states.values(),
                                  j1939_flags=self.j1939.status_flags if self.j1939 is not None else None)
        specs = sorted(mapping.tx, key=lambda t: (t.period_ms, t.mc.name))
        if mapping.operator_tx is not None and not self.cab_mode:
            specs.append(mapping.operator_tx)
        if mapping.status_tx is not None:
            specs.append(mapping.status_tx)
        self.tx = TxSchedule(specs, sender=self.sender, telemetry=tel, fills=self._fill_factories(),
                             period_ns=self.period_ns, stagger=cfg.stagger_tx, retries=cfg.tx_retries,
                             channel_name=cfg.channel_name, clock=clock)
        self._stop = False
        self.interrupted_by: str | None = None     # "SIGINT" / "SIGTERM" when a signal stopped the run
        self._k = 0
        self.t0: int | None = None
        self._next_stats_ns = 0
        self._cpu = (0, 0, 1)
        self.rt_report: dict = {}
        self.waiter: Waiter | None = None
        self._j1939_poll: Callable[[int], object] | None = None
        self._drops0: int | None = None

    def _fill_factories(self) -> dict[str, Callable[[TxSpec], Fill]]:
        """Message kind -> the factory binding its fill function (used once, at start)."""
        op, dv = self.op, self.mapping.direction_values
        return {"model": model_fill,
                "operator": lambda spec: operator_fill(spec, op, dv),
                "status": self._status.bind}

    # ---------------------------------------------------------------------------------------------
    # what callers read (the rest of the statistics: self.telemetry)
    @property
    def lateness(self) -> Histogram:
        return self.telemetry.lateness

    @property
    def cycle_time(self) -> Histogram:
        return self.telemetry.cycle_time

    @property
    def missed_at(self) -> list[int]:
        return self.telemetry.missed_at

    @property
    def gears_seen(self) -> list[tuple[float, int]]:
        return self.telemetry.gears_seen

    @property
    def ecm_gears(self) -> list[tuple[float, int, int]]:
        return self.telemetry.ecm_gears

    @property
    def cycles(self) -> int:
        return self.telemetry.cycles

    @cycles.setter
    def cycles(self, n: int) -> None:      # a harness that steps cycle() itself counts them
        self.telemetry.cycles = n

    # ---------------------------------------------------------------------------------------------
    def start(self, t0_ns: int | None = None) -> int:
        """Prepare a run starting at ``t0_ns`` (default: one period from now).  Returns t0.

        Binds the receive path, the send schedule and the cycle's callables to this run."""
        now = self.clock()
        # with J1939 the claims go out now and the run starts once they have settled (J1939-81: 250 ms)
        lead = max(self.period_ns, int(self.config.j1939_claim_wait_ms * 1e6)) if self.j1939 else self.period_ns
        self.t0 = self._t0 = t0 = t0_ns if t0_ns is not None else now + lead
        self._k = 0
        self.wd.reset(t0)
        rec = self.recorder
        # share the sink's log-time base (epoch anchored to CLOCK_MONOTONIC), unless the clock brings its own
        off = self.config.wall_offset_ns
        if off is None:
            off = rt.clock_offset_ns(rec.now_ns)
        self._wall_offset_ns = off
        tel = self.telemetry
        tel.t0, tel.wall_offset_ns = t0, off
        inputs = self.model.inputs
        self.rx.start(t0, inputs, rec, off)          # also: fail-safe values until the ECM speaks
        self.tx.start(t0, rec, off)                  # message i starts i cycles after t0
        self._next_stats_ns = t0 + int(self.config.stats_interval_s * 1e9)
        # the cycle's callables, bound once
        self._on_frame = on_frame = self.rx.on_frame
        self._recv_error = tel.recv_error
        # the inputs written each cycle through a memoryview of the model's array: the same float64
        # buffer, at half a numpy scalar write's cost
        self._inputs = float_view(inputs)
        self._outputs = self.model.outputs
        self._out_view = float_view(self.model.outputs)
        self._step = self.model.step
        self._rec_state = rec.state
        tel.event(now, "start", {"rate_hz": self.config.rate_hz, "mapping": self.mapping.source,
                                 "dbc": self.mapping.dbc_path, "cab_mode": self.cab_mode})
        # frames queued since the bus was opened (seconds old on a slow start) are not the ECM's present
        # state, and a backlog that overflowed the socket's queue would look like a counter skip:
        # discard those data frames (counted) so that the first cycle sees only frames of the run
        # itself; error frames (a bus-off before the start is news) are counted as usual
        tel.stale_discarded = 0
        for msg in pending(self.bus, 100_000):
            if msg.is_error_frame:
                on_frame(msg, now, -1)
            else:
                tel.stale_discarded += 1
        mi = socket_meminfo(self.bus)
        self._drops0 = mi[1] if mi is not None else None
        tel.socket_rcvbuf = mi[0] if mi is not None else None
        j = self.j1939
        self._j1939_poll = j.poll if j is not None else None
        if j is not None:         # after the discard: the replies to our claims are news
            j.start(now, sender=self.sender, sink=rec, wall_offset_ns=off, tx=self.tx, t0=t0)
        return t0

    def stop(self) -> None:
        """Ask the loop to stop at the end of the current cycle (thread- and signal-safe)."""
        self._stop = True
        self._status.stopping = True

    # ---------------------------------------------------------------------------------------------
    def cycle(self, deadline: int, wake: int, k: int) -> None:
        """One cycle's work for deadline index ``k`` (``deadline = t0 + k*period``)."""
        tel = self.telemetry
        # 1-2. drain and validate
        on_frame = self._on_frame
        budget_end = wake + self._rx_budget_ns
        clock = self.clock
        for msg in pending(self.bus, self.config.max_rx_per_cycle, self._recv_error):
            on_frame(msg, wake, k)
            if clock() > budget_end:           # a flood: the rest is drained next cycle
                tel.rx_budget_ended += 1
                break
        jp = self._j1939_poll
        if jp is not None:            # J1939 timers, BAM packets, the send gating after a contention
            jp(wake)
        # 3. watchdog (update() would change nothing before quiet_until_ns)
        wd = self.wd
        if wake > wd.quiet_until_ns:
            before = wd.state
            st = wd.update(wake)
            if st != before:
                self.rx.on_watchdog(before, st, wake)
        # 4. operator inputs
        op = self.op
        t0 = self._t0
        t_s = (deadline - t0) / 1e9
        src = self.operator_source
        if src is not None:
            src.sample(t_s, op)
        elif self.cab_mode:
            rx = self.rx
            if (rx.cab_last_ns is not None and not rx.cab_silent
                    and wake - rx.cab_last_ns > self._cab_timeout_ns):
                rx.cab_timed_out(wake, self.config.cab_timeout_ms)
        inp = self._inputs
        inp[self._i_accel] = op.accel_pct
        inp[self._i_brake] = op.service_brake_pct if op.service_brake_pct > op.left_brake_pct else op.left_brake_pct
        inp[self._i_park] = op.parking_brake
        if self._i_impl is not None:
            inp[self._i_impl] = op.implement_torque_Nm
        if self._i_grade is not None:
            inp[self._i_grade] = op.grade_pct
        # 5. model step
        self._step()
        sol = tel.pending_sol
        if sol:
            t = self.clock()
            period = self.period_ns
            for arr in sol:
                tel.sol_to_model.add(t - arr)
                # cycles between arrival and the step that used it (0 = same cycle)
                kc = k - ((arr - t0) // period) if arr >= t0 else 0
                if kc > tel.sol_to_model_cycles_max:
                    tel.sol_to_model_cycles_max = kc
                tel.await_speed.append(arr)
            sol.clear()
        outputs = self._outputs
        # the outputs as plain floats for the send fills and the summary tracking below: read through
        # a memoryview of the array (a few reads a cycle; a numpy scalar read and compare costs
        # several times as much, a tolist() of all of them more than the reads)
        out = self._out_view
        # 6. send what is due
        tx = self.tx
        if deadline >= tx.next_check_ns:
            tx.send_due(deadline, out)
        # summary tracking
        gear = out[self._o_gear]
        if gear != tel.last_gear:
            tel.last_gear = gear
            tel.gears_seen.append((round(t_s, 3), int(gear)))
        tieup = (int(out[self._o_faults]) & FAULT_TIEUP) != 0
        if tieup:
            tel.tieup_cycles += 1
            if tel.tieup_first_s is None:
                tel.tieup_first_s = round(t_s, 3)
        if tieup != tel.tieup:
            tel.tieup = tieup
            tel.event(deadline, "model_tieup", {"on": tieup})
        acc = out[self._o_acc]
        if acc > tel.peak_acc:
            tel.peak_acc = float(acc)
        elif acc < tel.peak_dec:
            tel.peak_dec = float(acc)
        # 7. recorder
        off = self._wall_offset_ns
        self._rec_state(deadline + off, outputs)   # type: ignore[arg-type]  # an ndarray; the sink decimates
        if deadline >= self._next_stats_ns:
            self._next_stats_ns += int(self.config.stats_interval_s * 1e9)
            self.recorder.stats(deadline + off, self.live_stats())

    def poll_peers(self, now: int) -> None:
        for p in self.peers:
            p.poll(now)

    # ---------------------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, *, install_signal_handlers: bool = True,
            waiter: Waiter | None = None, t0_ns: int | None = None) -> dict:
        """Run the loop in the calling thread until ``duration_s`` or :meth:`stop` / SIGINT / SIGTERM.

        ``waiter``: an object with ``wait(deadline_ns)`` (default :class:`gateway.rt.Waiter` from the
        config); tests pass one that moves a fake clock.
        """
        cfg = self.config
        tel = self.telemetry
        old_handlers = {}
        if install_signal_handlers and threading.current_thread() is threading.main_thread():
            def _handler(signum, frame):
                self.interrupted_by = signal.Signals(signum).name
                self.stop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                old_handlers[sig] = signal.signal(sig, _handler)
        setup = None
        if cfg.realtime:
            setup = rt.setup_realtime(fifo_priority=cfg.fifo_priority, cpu=cfg.cpu)
            self.rt_report = dict(setup.report)
            for r in rt.refusals(self.rt_report):
                tel.event(self.clock(), "realtime_refused", {"detail": r})
        else:
            self.rt_report = {"requested": False}
        # A sink with a writer *thread* (the process writer shares nothing) holds the GIL in long C
        # calls; Python hands the GIL to a waiting thread only after the switch interval (5 ms by
        # default): shorten it while the loop runs and take the GIL back before each deadline.
        old_switch = sys.getswitchinterval()
        shares_gil = self.recorder.shares_gil
        if shares_gil and cfg.switch_interval_s:
            sys.setswitchinterval(cfg.switch_interval_s)
        lead = cfg.gil_lead_ns if shares_gil else 0
        self.waiter = waiter = waiter if waiter is not None else rt.Waiter(cfg.strategy, cfg.spin_ns,
                                                                           gil_lead_ns=lead)
        if hasattr(waiter, "describe"):                      # a Waiter may describe itself
            self.rt_report["wake"] = waiter.describe()
        cpu0 = rt.cpu_times()
        wall0 = self.clock()
        try:
            self._run_loop(waiter, duration_s, t0_ns)
        finally:
            cpu1 = rt.cpu_times()
            wall1 = self.clock()
            self._cpu = (cpu1[0] - cpu0[0], cpu1[1] - cpu0[1], wall1 - wall0)
            if setup is not None:
                setup.restore()
            sys.setswitchinterval(old_switch)
            for sig, h in old_handlers.items():
                signal.signal(sig, h)
            tel.event(self.clock(), "stop", {"cycles": tel.cycles, "missed": tel.missed,
                                             **({"signal": self.interrupted_by} if self.interrupted_by else {})})
        return self.summary()

    def _run_loop(self, waiter: Waiter, duration_s: float | None, t0_ns: int | None = None) -> None:
        period = self.period_ns
        t0 = self.start(t0_ns)
        n_cycles = None if duration_s is None else int(round(duration_s * self.config.rate_hz))
        wait = waiter.wait
        clock = self.clock
        cycle = self.cycle
        tel = self.telemetry
        lat_add = tel.lateness.add
        ct_add = tel.cycle_time.add
        wt_add = tel.work_time.add
        late_cycles = tel.late_cycles
        k = 0
        peers = self.peers
        while not self._stop and (n_cycles is None or k < n_cycles):
            deadline = t0 + k * period
            wait(deadline)
            wake = clock()
            lat_add(wake - deadline)
            cycle(deadline, wake, k)
            t_work = clock()
            if peers:
                for p in peers:
                    p.poll(t_work)
            end = clock()
            work = end - wake
            ct_add(work)
            wt_add(t_work - wake)
            if work > tel.cycle_max_since_status:
                tel.cycle_max_since_status = work
            tel.cycles += 1
            nxt = deadline + period
            if (end > nxt or wake - deadline > period) and len(late_cycles) < MAX_LATE_CYCLES:
                late_cycles.append((round((deadline - t0) / 1e9, 4), (wake - deadline) / 1e3, work / 1e3))
            if end > nxt:
                tel.missed += 1
                # why: woke so late that no cycle could fit, or the cycle itself ran over (its own
                # work or a preemption during it: in a VM, guest CPU time includes host steal, so the
                # two cannot be told apart from inside)
                tel.missed_causes.inc("woke_late" if wake - deadline >= period // 2 else "overran")
                if len(tel.missed_at) < MAX_MISSED_AT:
                    tel.missed_at.append(k)
                k_new = (end - t0) // period + 1
                if n_cycles is not None and k_new > n_cycles:
                    k_new = n_cycles
                tel.skipped += max(0, k_new - (k + 1))
                k = k_new
            else:
                k += 1
        self._k = k
        self._after_loop(clock(), k)

    def _after_loop(self, end: int, k: int) -> None:
        """The frames the loop left in its socket: the last cycle's drain may end at its time budget (or
        ``max_rx_per_cycle``) with frames still queued, a backlog a slow or stalled loop built up, and
        nothing would read them.  Those that arrived before the loop ended (``end``, by the frame's bus
        timestamp) go through the receive path now: validated, counted, recorded, in no model step
        (``rx.drained_at_stop``); the first later one ends the drain.  Then the kernel's count of
        frames dropped at the socket during the run (``rx.socket_drops``)."""
        tel = self.telemetry
        on_frame = self.rx.on_frame
        last = end + self._wall_offset_ns
        for msg in pending(self.bus, 100_000, self._recv_error):
            ts = msg.timestamp
            if ts and int(ts * 1e9) > last:
                break
            tel.drained_at_stop += 1
            on_frame(msg, end, k)
        mi = socket_meminfo(self.bus)
        if mi is not None and self._drops0 is not None:
            tel.socket_drops = mi[1] - self._drops0

    # ---------------------------------------------------------------------------------------------
    def live_stats(self) -> dict:
        """The periodic ``stats`` record (every ``stats_interval_s``): counters, the watchdog state, the
        model's gear and the frame totals (what a live status line shows)."""
        tel = self.telemetry
        return {**tel.live_stats(watchdog=self.wd, rx=list(self.rx.states.values()), sender=self.sender),
                "gear": gear_name(int(tel.last_gear or 0)), "rx_frames": tel.rx_total, "tx_sent": self.sender.sent}

    def summary(self) -> dict:
        s = self.telemetry.summary(rate_hz=self.config.rate_hz, rx=list(self.rx.states.values()),
                                   tx=self.tx.states, sender=self.sender, watchdog=self.wd,
                                   realtime=self.rt_report, cpu=self._cpu)
        if self.j1939 is not None:
            s["j1939"] = self.j1939.summary()
        # a run stopped by SIGINT/SIGTERM is not a finished run: the CLI says so and exits 130
        s["interrupted_by"] = self.interrupted_by
        return s
