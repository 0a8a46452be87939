"""Real-time support for the gateway loop: the wake strategy and the process set-up.

Wake strategy (evidence in docs/gateway.md and ``loaderhil bench loop``): a plain absolute
``clock_nanosleep`` wakes 0.1 ms late at the median and most of a period late at p99 on these 2-vCPU
virtual machines, so :class:`Waiter` sleeps (absolute, ``TIMER_ABSTIME``, timer slack 1 ns) until
``spin_ns`` before the deadline and spins on ``CLOCK_MONOTONIC`` for the rest, with the GIL released.
The spin costs CPU (about ``spin_ns / period`` of one core); that cost is reported.

All times are ``time.monotonic_ns()`` (CLOCK_MONOTONIC, the clock ``gateway._rt`` uses too).
Deadlines are absolute: ``deadline_k = t0 + k * period``; nothing accumulates drift.

:func:`setup_realtime` applies, when permitted, SCHED_FIFO, CPU affinity and ``mlockall`` and returns
a report of what was applied and what was refused (never raises for a refusal).
"""
from __future__ import annotations

import gc
import os
import threading
import time
from collections.abc import Callable

try:
    from gateway import _rt
except ImportError as _exc:  # the C extension is not built: Python fallback, reported
    _rt = None  # type: ignore[assignment]
    _RT_IMPORT_ERROR: str | None = f"{type(_exc).__name__}: {_exc}"
else:
    _RT_IMPORT_ERROR = None

now_ns = time.monotonic_ns


def clock_offset_ns(other: Callable[[], int] = time.time_ns, mono: Callable[[], int] = now_ns,
                    samples: int = 7) -> int:
    """``other() - mono()`` (the wall clock's offset from the monotonic one, by default), measured
    ``samples`` times between two monotonic reads; the pair with the shortest bracket wins (its
    midpoint).  One plain difference is off by as long as the process is preempted between the two
    reads, which on a starved guest is milliseconds: every frame timestamp is then shifted by that
    much against the loop's clock."""
    best_w = 1 << 62
    off = 0
    for _ in range(max(1, samples)):
        a = mono()
        o = other()
        b = mono()
        if b - a < best_w:
            best_w = b - a
            off = o - (a + (b - a) // 2)
    return off

#: default spin before each deadline: the fewest host-induced late wake-ups below the RT-throttling
#: limit in the interleaved comparison of docs/gateway.md ("Wake strategy"); costs ~73 % of a core
DEFAULT_SPIN_NS = 700_000

STRATEGIES = ("hybrid", "sleep", "spin")


def have_c_waiter() -> bool:
    return _rt is not None


class Waiter:
    """Wait for absolute CLOCK_MONOTONIC deadlines.

    ``strategy``: ``"hybrid"`` (absolute sleep to ``deadline - spin_ns``, then spin; the default),
    ``"sleep"`` (absolute sleep to the deadline only) or ``"spin"`` (spin only: one core at 100 %).
    ``wait(deadline_ns) -> lateness_ns`` (>= 0; measured when the wait ends).
    """

    def __init__(self, strategy: str = "hybrid", spin_ns: int = DEFAULT_SPIN_NS,
                 timer_slack_ns: int | None = 1, gil_lead_ns: int = 0):
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown wake strategy {strategy!r} (one of {', '.join(STRATEGIES)})")
        self.strategy = strategy
        if strategy == "sleep":
            spin_ns = 0
        elif strategy == "spin":
            spin_ns = 1 << 62
        self.spin_ns = int(spin_ns)
        #: the last part of the spin is done holding the GIL (see gateway._rt.sleep_until)
        self.gil_lead_ns = max(0, min(int(gil_lead_ns), self.spin_ns))
        self.timer_slack_ns = timer_slack_ns
        self.backend = "c" if _rt is not None else "python"
        self.slack_applied: int | None = None
        if timer_slack_ns is not None:
            self.slack_applied = set_timer_slack(timer_slack_ns)
        if _rt is not None:
            self.wait = self._wait_c
        else:
            self.wait = self._wait_py

    def _wait_c(self, deadline_ns: int) -> int:
        return _rt.sleep_until(deadline_ns, self.spin_ns, self.gil_lead_ns)

    def _wait_py(self, deadline_ns: int) -> int:
        t = now_ns()
        wake = deadline_ns - self.spin_ns
        if t < wake:
            time.sleep((wake - t) * 1e-9)
        t = now_ns()
        while t < deadline_ns:
            t = now_ns()
        return t - deadline_ns

    def describe(self) -> dict:
        return {"strategy": self.strategy, "spin_us": None if self.strategy == "spin" else self.spin_ns / 1000,
                "backend": self.backend, "timer_slack_ns": self.slack_applied,
                **({"c_extension_error": _RT_IMPORT_ERROR} if _RT_IMPORT_ERROR else {})}


def set_timer_slack(ns: int) -> int | None:
    """Set this thread's timer slack (prctl PR_SET_TIMERSLACK); returns the value in effect or None."""
    if _rt is not None:
        try:
            _rt.set_timer_slack(int(ns))
            return _rt.get_timer_slack()
        except OSError:
            return None
    try:  # ctypes fallback
        import ctypes  # noqa: PLC0415
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30
        if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(ns)), 0, 0, 0) != 0:
            return None
        return int(libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        return None


def bare_loop(period_ns: int, cycles: int, spin_ns: int, start_ns: int = 0):
    """The C baseline loop (see ``gateway._rt.bare_loop``) as a numpy int64 array of lateness in ns.

    -1 = deadline skipped (had passed), -2 = not run (stopped by a signal).
    """
    import numpy as np  # noqa: PLC0415

    if _rt is None:
        raise RuntimeError(f"gateway._rt is not built: {_RT_IMPORT_ERROR}")
    return np.frombuffer(_rt.bare_loop(int(period_ns), int(cycles), int(spin_ns), int(start_ns)),
                         dtype=np.int64)


# ------------------------------------------------------------------------------------------------
# process set-up

class RealtimeSetup:
    """What :func:`setup_realtime` did; ``report`` is a JSON-able dict; ``restore()`` undoes it."""

    def __init__(self):
        self.report: dict = {}
        self._prev_sched = None
        self._prev_affinity = None
        self._locked = False
        self._gc_was_enabled = None

    def restore(self) -> None:
        try:
            if self._prev_sched is not None:
                policy, prio = self._prev_sched
                os.sched_setscheduler(0, policy, os.sched_param(prio))
        except OSError:
            pass
        try:
            if self._prev_affinity is not None:
                os.sched_setaffinity(0, self._prev_affinity)
        except OSError:
            pass
        if self._locked and _rt is not None:
            try:
                _rt.munlockall()
            except OSError:
                pass
        if self._gc_was_enabled:
            gc.enable()
        self._prev_sched = self._prev_affinity = None
        self._locked = False


def _pick_cpu() -> int | None:
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except OSError:
        return None
    return cpus[-1] if cpus else None


def setup_realtime(*, fifo_priority: int | None = 50, cpu: int | None | str = "auto",
                   lock_memory: bool = True, disable_gc: bool = True) -> RealtimeSetup:
    """Apply the real-time settings to the calling thread when permitted; report refusals.

    ``fifo_priority=None`` keeps SCHED_OTHER.  ``cpu="auto"`` pins to the highest CPU of the current
    affinity set (leaving CPU 0 to the rest of the machine), ``None`` leaves the affinity alone.
    """
    s = RealtimeSetup()
    rep = s.report
    rep["thread"] = threading.current_thread().name
    # SCHED_FIFO
    if fifo_priority is None:
        rep["sched_fifo"] = {"applied": False, "reason": "not requested"}
    else:
        try:
            prev = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo_priority)))
            s._prev_sched = prev
            rep["sched_fifo"] = {"applied": True, "priority": int(fifo_priority)}
        except (OSError, AttributeError) as exc:
            rep["sched_fifo"] = {"applied": False, "reason": f"{type(exc).__name__}: {exc}"}
    # affinity
    if cpu is None:
        rep["affinity"] = {"applied": False, "reason": "not requested"}
    else:
        target = _pick_cpu() if cpu == "auto" else int(cpu)
        try:
            prev_aff = os.sched_getaffinity(0)
            if target is None:
                raise OSError("no CPU available")
            if len(prev_aff) < 2 and cpu == "auto":
                rep["affinity"] = {"applied": False, "reason": "only one CPU available"}
            else:
                os.sched_setaffinity(0, {target})
                s._prev_affinity = prev_aff
                rep["affinity"] = {"applied": True, "cpu": target}
        except (OSError, ValueError) as exc:
            rep["affinity"] = {"applied": False, "reason": f"{type(exc).__name__}: {exc}"}
    # mlockall
    if not lock_memory:
        rep["mlockall"] = {"applied": False, "reason": "not requested"}
    elif _rt is None:
        rep["mlockall"] = {"applied": False, "reason": f"gateway._rt not built ({_RT_IMPORT_ERROR})"}
    else:
        try:
            _rt.mlockall(_rt.MCL_CURRENT | _rt.MCL_FUTURE)
            s._locked = True
            rep["mlockall"] = {"applied": True}
        except OSError as exc:
            rep["mlockall"] = {"applied": False, "reason": f"OSError: {exc}"}
    # garbage collector: collect now, then keep it off during the loop (no GC pauses in a cycle)
    if disable_gc:
        s._gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        rep["gc"] = "disabled during the loop (collected and frozen before)"
    return s


def refusals(report: dict) -> list[str]:
    """Human-readable list of the settings that were requested but refused."""
    out = []
    for key in ("sched_fifo", "affinity", "mlockall"):
        r = report.get(key)
        if isinstance(r, dict) and not r.get("applied") and r.get("reason") != "not requested":
            out.append(f"{key}: {r.get('reason')}")
    return out


def cpu_times() -> tuple[int, int]:
    """(this thread's CPU ns, this process's CPU ns)."""
    return time.thread_time_ns(), time.process_time_ns()
