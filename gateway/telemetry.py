"""What one gateway run measured and counted, and the summary built from it.

:class:`Telemetry` is the loop's statistics: the timing histograms (wake-up lateness, cycle time,
the gateway's own work time, the two solenoid-frame latencies), the cycle accounting (missed,
skipped, late cycles), the receive and send counters that are not per message (per-message counters
live with the receive and send states, :mod:`gateway.rx` / :mod:`gateway.tx`), what the model did
(gears, peak accelerations), and the event log.  It only holds numbers: the receive path, the send
path and the loop write into it (plain attribute updates, no calls on the hot path beyond
``Histogram.add``), and :meth:`Telemetry.summary` turns it, together with those states, into the
dict that ``Gateway.run`` returns (its keys are the gateway's reporting interface: ``loaderhil run
--json``, the demo, the benchmarks and the tests read them).

Every histogram is a :class:`gateway.stats.Histogram` (1 us bins, O(1) ``add``); every list that
grows with the run is capped.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from gateway.bus import SafeSender
from gateway.interfaces import RecordSink
from gateway.stats import Counters, Histogram
from gateway.watchdog import STATE_NAMES, EcmWatchdog
from powertrain.gears import gear_name

MAX_EVENTS = 10_000            # the event log keeps the newest (drops 1000 at a time)
MAX_LATE_CYCLES = 50           # late cycles listed in the summary
MAX_MISSED_AT = 10_000         # deadline indices of missed cycles kept (benchmark correlation)
MAX_UNKNOWN_IDS = 256          # unknown identifiers listed by id (the rest only counted)
MAX_ECM_GEARS = 1000           # ECM gear reports kept (changes only; the oldest dropped, counted)
#: the ECM's measured cycle differs from its DBC cycle by more than this fraction: a warning
CYCLE_MISMATCH = 0.25


class Telemetry:
    """Counters and histograms of one run.  ``sink`` receives every event (:meth:`event`)."""

    def __init__(self, sink: RecordSink):
        self.sink = sink
        #: the run's start (CLOCK_MONOTONIC ns) and log-time offset, set by ``Gateway.start``
        self.t0: int | None = None
        self.wall_offset_ns = 0
        # -- timing
        self.lateness = Histogram()
        self.cycle_time = Histogram()
        self.work_time = Histogram()                       # gateway work only (no peers)
        self.sol_to_speed = Histogram(max_ns=200_000_000)
        self.sol_to_model = Histogram(max_ns=200_000_000)
        self.sol_to_model_cycles_max = 0
        #: latency probes in flight: arrival (ns) of solenoid frames not yet stepped / not yet answered
        self.pending_sol: list[int] = []
        self.await_speed: list[int] = []
        # -- cycles
        self.cycles = 0
        self.missed = 0
        self.missed_causes = Counters()
        self.missed_at: list[int] = []                    # deadline index of each missed cycle
        self.skipped = 0
        self.late_cycles: list[tuple[float, float, float]] = []   # (t_s, lateness_us, work_us), capped
        self.cycle_max_since_status = 0                   # longest cycle since the last status frame
        # -- receive
        self.rx_total = 0
        self.unknown_ids = Counters()
        self.unknown_total = 0
        self.stale_discarded = 0           # data frames queued before start() (discarded, counted)
        #: frames the kernel dropped at the gateway's socket (receive queue full) during the run; None
        #: where the bus cannot say (not SocketCAN); and the socket's receive buffer (bytes)
        self.socket_drops: int | None = None
        self.socket_rcvbuf: int | None = None
        #: frames still queued when the loop ended that had arrived before its end: received after it
        #: (Gateway._after_loop), counted in every other count too
        self.drained_at_stop = 0
        self.error_frames = 0
        self.bus_off_frames = 0
        self.bus_off = False               # set by a bus-off error frame, cleared by CAN_ERR_RESTARTED
        self.bus_restarts = 0
        self.fd_frames = 0                 # CAN FD frames received (none is taken for an ECM frame)
        self.remote_frames = 0             # remote frames (counted apart; never an ECM frame)
        self.unknown_ids_unlisted = 0      # frames of unknown ids beyond the first MAX_UNKNOWN_IDS ids
        self.rx_errors = Counters()                        # recv() raising, by exception type
        self.rx_budget_ended = 0                           # drains ended by the time budget (a flood)
        self.own_echo = 0
        self.cab_frames = 0
        self.cab_rejected = Counters()
        self.cab_timeouts = 0
        self.event_counts = Counters()                     # frame_rejected events by reason (capped)
        # -- send
        self.tx_retries = 0
        self.tx_gave_up = 0
        # -- the model and the ECM
        self.gears_seen: list[tuple[float, int]] = []      # (t_s, model gear) on change
        self.ecm_gears: list[tuple[float, int, int]] = []  # (t_s, selected, current) on change, bounded
        self.ecm_gears_dropped = 0
        # the model's tie-up fault flag (powertrain.signals.FAULT_TIEUP): now, cycles with it, first time
        self.tieup = False
        self.tieup_cycles = 0
        self.tieup_first_s: float | None = None
        self.last_gear: float | None = None
        self.last_ecm: tuple[Any, Any] | None = None
        self.peak_acc = 0.0
        self.peak_dec = 0.0
        # -- events
        self.events: list[tuple[float, str, dict]] = []

    # ---------------------------------------------------------------------------------------------
    def event(self, now_ns: int, kind: str, detail: dict) -> None:
        """Log an event at ``now_ns`` (CLOCK_MONOTONIC): in the summary and to the sink."""
        t = (now_ns - self.t0) / 1e9 if self.t0 is not None else 0.0
        self.events.append((round(t, 4), kind, detail))
        if len(self.events) > MAX_EVENTS:
            del self.events[:1000]
        self.sink.event(now_ns + self.wall_offset_ns, kind, detail)

    def ecm_gear_change(self, t_s: float, selected: Any, current: Any) -> None:
        """The ECM reported other gears: kept (changes only), at most :data:`MAX_ECM_GEARS`."""
        g = self.ecm_gears
        g.append((t_s, selected, current))
        if len(g) > MAX_ECM_GEARS:
            del g[:100]
            self.ecm_gears_dropped += 100

    def recv_error(self, exc: BaseException) -> None:
        """``bus.recv()`` raised (the drain's error callback): counted by exception type."""
        self.rx_errors.inc(type(exc).__name__)

    # ---------------------------------------------------------------------------------------------
    def live_stats(self, *, watchdog: EcmWatchdog, rx: Sequence[Any], sender: SafeSender) -> dict:
        """The periodic ``stats`` record of the sink (every ``stats_interval_s``)."""
        return {"cycles": self.cycles, "missed_cycles": self.missed,
                "lateness_max_us": self.lateness.max / 1000, "cycle_time_max_us": self.cycle_time.max / 1000,
                "watchdog": STATE_NAMES[watchdog.state],
                "rx_ok": {r.name: r.ok for r in rx},
                "rx_rejected": {r.name: dict(r.rejected) for r in rx if r.rejected},
                "tx_failed": sender.failed, "unknown_ids": self.unknown_total,
                "error_frames": self.error_frames, "tieup": self.tieup}

    def summary(self, *, rate_hz: float, rx: Sequence[Any], tx: Sequence[Any], sender: SafeSender,
                watchdog: EcmWatchdog, realtime: dict, cpu: tuple[int, int, int]) -> dict:
        """The run's summary.  ``rx``/``tx``: the per-message receive / send states; ``cpu``:
        (loop thread ns, process ns, wall ns)."""
        lat = self.lateness.summary_us()
        ct = self.cycle_time.summary_us()
        wall = max(1, cpu[2])
        gears = [g for _, g in self.gears_seen]
        return {
            "cycles": self.cycles,
            "missed_cycles": self.missed,
            "skipped_deadlines": self.skipped,
            "missed_by_cause": dict(self.missed_causes),
            "rate_hz": rate_hz,
            "p50_jitter_us": lat.get("p50_us"),
            "p99_jitter_us": lat.get("p99_us"),
            "max_jitter_us": lat.get("max_us"),
            "wake_lateness": lat,
            "cycle_time": ct,
            "work_time_gateway_only": self.work_time.summary_us(),
            "solenoid_to_speed_frame": self.sol_to_speed.summary_us(),
            "solenoid_to_model": {**self.sol_to_model.summary_us(),
                                  "cycles_max": self.sol_to_model_cycles_max},
            "cpu": {"loop_thread_pct": round(100.0 * cpu[0] / wall, 1),
                    "process_pct_of_one_core": round(100.0 * cpu[1] / wall, 1),
                    "wall_s": round(wall / 1e9, 3)},
            "rx": {"frames": self.rx_total,
                   "stale_discarded_at_start": self.stale_discarded,
                   "ok": {r.name: r.ok for r in rx},
                   "rejected": {r.name: dict(r.rejected) for r in rx},
                   "rejected_total": sum(sum(r.rejected.values()) for r in rx),
                   "unknown_ids": self.unknown_total,
                   "unknown_by_id": {f"0x{k:X}": v for k, v in sorted(self.unknown_ids.items())[:20]},
                   "unknown_listed_ids": len(self.unknown_ids),
                   "unknown_unlisted": self.unknown_ids_unlisted,
                   "sequence": {r.name: r.summary() for r in rx},
                   "remote_frames": self.remote_frames,
                   "fd_frames": self.fd_frames,
                   "error_frames": self.error_frames,
                   "bus_off_frames": self.bus_off_frames,
                   "bus_off": self.bus_off,
                   "bus_restarts": self.bus_restarts,
                   "recv_errors": dict(self.rx_errors),
                   "drain_budget_ended": self.rx_budget_ended,
                   "socket_drops": self.socket_drops,
                   "socket_rcvbuf": self.socket_rcvbuf,
                   "drained_at_stop": self.drained_at_stop,
                   "own_frames_seen": self.own_echo,
                   "cab_frames": self.cab_frames, "cab_rejected": dict(self.cab_rejected),
                   "cab_timeouts": self.cab_timeouts},
            "tx": {"sent": sender.sent, "failed": sender.failed,
                   "errors": dict(sender.errors), "retries": self.tx_retries,
                   "gave_up": self.tx_gave_up,
                   "by_message": {t.name: {"sent": t.sent, "failed": t.failed} for t in tx}},
            "watchdog": watchdog.summary(),
            "gears_seen": sorted({gear_name(g) for g in gears}, key=lambda s: (s == "N", s)),
            "gear_sequence": [gear_name(g) for g in dedupe(gears)],
            "gear_changes": [[t, gear_name(g)] for t, g in self.gears_seen],
            "ecm_reported_gears": [[t, s, c] for t, s, c in self.ecm_gears[-200:]],
            "ecm_reported_gears_dropped": self.ecm_gears_dropped,
            "model_tieup": {"now": self.tieup, "cycles": self.tieup_cycles, "first_s": self.tieup_first_s},
            "peak_fore_aft_accel_mps2": round(self.peak_acc, 3),
            "peak_fore_aft_decel_mps2": round(self.peak_dec, 3),
            "late_cycles": [list(x) for x in self.late_cycles],
            "realtime": realtime,
            "events": [list(e) for e in self.events[:200]],
        }


def dedupe(seq: Iterable[Any]) -> list[Any]:
    """``seq`` without consecutive repeats."""
    out: list[Any] = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out
