"""The ECM watchdog state machine (gateway.watchdog), driven with explicit times."""
from __future__ import annotations

import types

from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.watchdog import HOLD, RELEASE, RUNNING, STARTING, EcmWatchdog

#: the watchdog's fields: its slots' descriptors (member descriptors interpreted, getset descriptors when
#: gateway.native serves the compiled class, which has no __slots__ attribute)
_FIELDS = sorted(k for k, v in vars(EcmWatchdog).items()
                 if isinstance(v, (types.MemberDescriptorType, types.GetSetDescriptorType)) and not k.startswith("__"))

MS = 1_000_000


def wd():
    return EcmWatchdog(timeout_ns=50 * MS, hold_ns=200 * MS, recover_frames=3)


def test_starts_released_then_runs_on_first_frame():
    w = wd()
    assert w.state == STARTING and w.failsafe_active and not w.applies_frames
    assert w.frame_ok(10 * MS) == RUNNING and w.applies_frames


def test_never_any_frame_releases_and_is_counted():
    w = wd()
    assert w.update(249 * MS) == STARTING
    assert w.update(251 * MS) == RELEASE
    assert w.timeouts == 1 and w.releases == 1


def test_silence_hold_then_release():
    w = wd()
    w.frame_ok(0)
    assert w.update(50 * MS) == RUNNING           # exactly the timeout: not yet
    assert w.update(51 * MS) == HOLD
    assert not w.applies_frames and not w.failsafe_active   # hold = keep the last state
    assert w.update(250 * MS) == HOLD
    assert w.update(251 * MS) == RELEASE
    assert w.failsafe_active and w.timeouts == 1 and w.releases == 1


def test_recovery_needs_trusted_frames_within_the_window():
    w = wd()
    w.frame_ok(0)
    w.update(300 * MS)
    assert w.state == RELEASE
    assert w.frame_ok(310 * MS) == RELEASE
    w.frame_bad()                                  # a rejected frame is counted, it does not restart
    assert w.frame_ok(320 * MS) == RELEASE
    assert w.frame_ok(330 * MS) == RUNNING
    assert w.recoveries == 1 and w.rejected_while_recovering == 1
    assert w.longest_silence_ns >= 300 * MS


def test_rejected_frames_cannot_hold_the_failsafe():
    """Issue 9: one rejected frame per ECM period kept the gateway in RELEASE until the run ended."""
    w = wd()
    w.frame_ok(0)
    w.update(300 * MS)
    for k in range(3):
        w.frame_bad()
        w.frame_ok((310 + 10 * k) * MS)
        w.frame_bad()
    assert w.state == RUNNING and w.rejected_while_recovering == 5     # the 6th: after recovery


def test_a_gap_in_the_window_restarts_the_recovery():
    w = wd()
    w.frame_ok(0)
    w.update(300 * MS)
    w.frame_ok(310 * MS)
    w.frame_ok(320 * MS)
    assert w.frame_ok(380 * MS) == RELEASE         # 60 ms after the previous: a new window
    assert w.frame_ok(390 * MS) == RELEASE
    assert w.frame_ok(400 * MS) == RUNNING


def test_recovery_from_hold_without_release():
    w = wd()
    w.frame_ok(0)
    w.update(60 * MS)
    assert w.state == HOLD
    for t in (70, 80, 90):
        w.frame_ok(t * MS)
    assert w.state == RUNNING and w.releases == 0


def test_sparse_frames_do_not_count_as_consecutive():
    w = wd()
    w.frame_ok(0)
    w.update(400 * MS)
    for t in (500, 600, 700, 800):                # each more than the timeout after the previous
        w.frame_ok(t * MS)
        w.update(t * MS)
    assert w.state == RELEASE


@settings(max_examples=300, deadline=None)
@given(steps=st.lists(st.tuples(st.sampled_from(["ok", "bad", "tick"]), st.integers(0, 120_000_000)),
                      min_size=1, max_size=80))
def test_update_changes_nothing_until_quiet_until(steps):
    """The loop skips update() while now <= quiet_until_ns: the same states, counts and silences."""
    every, skipping = EcmWatchdog(50e6, 250e6, 3), EcmWatchdog(50e6, 250e6, 3)
    t = 1_000_000_000
    every.reset(t)
    skipping.reset(t)
    for what, dt in steps:
        t += dt
        for wd in (every, skipping):
            if what == "ok":
                wd.frame_ok(t)
            elif what == "bad":
                wd.frame_bad()
        every.update(t)
        if t > skipping.quiet_until_ns:
            skipping.update(t)
        assert {k: getattr(every, k) for k in _FIELDS} == {k: getattr(skipping, k) for k in _FIELDS}
