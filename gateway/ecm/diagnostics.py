"""The stand-in ECM's sensor diagnostics and fault reactions (pure: no bus, no clock).

A real transmission ECM judges its speed inputs and falls back to a limp mode when one is lost or
implausible; the real ECM on the bench has its own rules, these are the emulator's (documented in
docs/campaigns.md, "The emulator's fault reactions"), so that campaigns can test fault insertion in CI.

Per ECM tick (10 ms) :meth:`SensorMonitor.update` gets the latest engine, output and input (turbine)
speeds with their age (time since the last frame that carried them) and whether the value was
"not available" (J1939 all-ones, or anything above the DBC range), plus the gear state:

* **lost**: no frame for ``lost_timeout_s`` (250 ms = 25 frames at 10 ms; a speed never received yet
  is not judged), or the value is "not
  available";
* **implausible** (output and input speed only): in an engaged gear, no shift in process, the
  turbine speed differs from ``output * ratio`` by more than ``tol_rpm + tol_frac * turbine`` for
  ``persist_s`` (200 ms) without a break.  A frozen, offset, stuck or slow signal fails this as soon
  as the machine's speed changes; zero-mean noise that crosses the band only now and then does not.

Reactions (:attr:`SensorMonitor.reaction`):

* engine speed lost -> ``"neutral"``: the ECM commands neutral (clutch 3 alone, both directional
  clutches released) and stays there; after the signal is healthy again for ``heal_s`` the machine
  re-engages only once the lever has been through N;
* output or input speed lost or implausible -> ``"hold"``: the ECM keeps the gear it has; no
  upshift, no downshift (automatic, buttons, TC1 requests are refused and counted), the lever's N
  still neutralises.  The hold ends ``heal_s`` after the signal is healthy again.

Every diagnosis and reaction change is an event ``(t_s, kind, detail)`` in :attr:`events`.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class DiagConfig:
    lost_timeout_s: float = 0.25       # no frame this long = signal lost (25 frames of 10 ms)
    tol_rpm: float = 50.0              # plausibility band: turbine vs output * ratio ...
    tol_frac: float = 0.05             # ... plus this fraction of the turbine speed
    persist_s: float = 0.2             # mismatch this long without a break = implausible
    heal_s: float = 1.0                # a signal healthy this long ends its fault
    enabled: bool = True


SIGNALS = ("engine", "output", "input")


class SensorMonitor:
    """Diagnoses the speed inputs; :attr:`reaction` is None, ``"hold"`` or ``"neutral"``."""

    def __init__(self, config: DiagConfig | None = None):
        self.cfg = config or DiagConfig()
        self.reset()

    def reset(self) -> None:
        self.faulty: dict[str, str | None] = {s: None for s in SIGNALS}   # None, "lost", "implausible"
        self._bad_since: dict[str, float | None] = {s: None for s in SIGNALS}
        self._ok_since: dict[str, float | None] = {s: None for s in SIGNALS}
        self._mismatch_since: float | None = None
        self.reaction: str | None = None
        self.events: list[tuple[float, str, dict]] = []
        self.diagnoses = 0

    def update(self, t: float, *, ages: dict[str, float], na: dict[str, bool], engine_rpm: float,
               output_rpm: float, input_rpm: float, ratio: float, engaged: bool, shifting: bool) -> str | None:
        c = self.cfg
        if not c.enabled:
            return None
        # plausibility of the shaft speeds (only when a gear is engaged and steady)
        implausible = False
        lost_s = c.lost_timeout_s
        # both shaft speeds fresh (spelled out: a generator per 10 ms tick costs more than the test)
        fresh = ages["output"] <= lost_s and not na["output"] and ages["input"] <= lost_s and not na["input"]
        if engaged and not shifting and fresh and ratio > 0:
            err = abs(abs(input_rpm) - abs(output_rpm) * ratio)
            if err > c.tol_rpm + c.tol_frac * abs(input_rpm):
                if self._mismatch_since is None:
                    self._mismatch_since = t
                implausible = t - self._mismatch_since >= c.persist_s - 1e-9
            else:
                self._mismatch_since = None
        else:
            self._mismatch_since = None
        for s in SIGNALS:
            if ages[s] > c.lost_timeout_s or na[s]:
                state: str | None = "lost"
            elif implausible and s in ("output", "input"):
                state = "implausible"
            else:
                state = None
            cur = self.faulty[s]
            if state is not None:
                self._ok_since[s] = None
                if cur is None:
                    self.faulty[s] = state
                    self.diagnoses += 1
                    self.events.append((round(t, 3), "ecm_diagnosis", {"signal": s, "fault": state}))
            elif cur is not None:
                since = self._ok_since[s]
                if since is None:
                    self._ok_since[s] = t
                elif t - since >= c.heal_s - 1e-9:
                    self.faulty[s] = None
                    self._ok_since[s] = None
                    self.events.append((round(t, 3), "ecm_diagnosis", {"signal": s, "fault": "healed"}))
        if self.faulty["engine"] is not None:
            reaction: str | None = "neutral"
        elif self.faulty["output"] is not None or self.faulty["input"] is not None:
            reaction = "hold"
        else:
            reaction = None
        if reaction != self.reaction:
            self.events.append((round(t, 3), "ecm_reaction", {"from": self.reaction, "to": reaction}))
            self.reaction = reaction
        return reaction
