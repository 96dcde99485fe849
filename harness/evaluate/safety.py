"""Safe stop: watching a run for divergence while it goes, and the safety facts of its summary.

- ``DivergenceWatch`` (fed the messages as they arrive, by the orchestrator and by lockstep runs):
  the first PlantTruth whose tracking error ‖e1‖ = ‖q − q^d(t)‖₂ exceeds
  ``sim.divergence_error_rad`` (or is not finite), or the first ControllerTelemetry marked
  ``non_finite`` (the law produced NaN/inf), gives the reason that ends the run at once — naming
  the value, the limit and the run time t = (t_sample_ns − t0)/1e9 s, t0 the controller's
  reported origin (the truth is judged once it is known: it is on the plant's clock, like the
  truth; the orchestrator's start may be another host's clock).
- ``safety_facts`` (summary.json ``safe_stop``): the first plant watchdog trip in the run window
  (time and text), the first e-stop the emulator's robot latched in it (time and what latched it:
  a STOP frame the bridge sent, or any other frame on the Estop ID that is not a valid CLEAR),
  whether the run was stopped for divergence, and the torque the plant applied at its last truth
  sample — zero after any stop, which is what "ends with zero torque" checks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from harness.evaluate.data import RunData, in_window
from harness.evaluate.source import Received
from harness.scenario import Scenario
from harness.wire.enums import ESTOP_LATCHED, EventKind, Role
from harness.wire.messages import ControllerTelemetry, Event, PlantTruth

DIVERGENCE_PREFIX = "diverged at t = "
"""Every divergence reason starts with this (the summary finds the stop by it)."""


class DivergenceWatch:
    """See the module docstring. ``feed`` returns the reason once (then ``reason`` keeps it)."""

    def __init__(self, scenario: Scenario, reference: Any, t_start_ns: int | None = None) -> None:
        self.limit_rad = float(scenario.sim.divergence_error_rad)
        self.reference = reference
        self.t0_ns = t_start_ns
        self.t0_reported = False
        self.reason: str | None = None
        self.t_ns: int | None = None
        self.max_error_rad = 0.0

    def start(self, t_start_ns: int) -> None:
        """The run started (the origin until the controller reports its own)."""
        if self.t0_ns is None or not self.t0_reported:
            self.t0_ns = t_start_ns

    def feed(self, items: Iterable[Received]) -> str | None:
        if self.reason is not None:
            return None
        for r in items:
            m = r.msg
            if isinstance(m, Event):
                if m.node == Role.CONTROLLER and m.kind == EventKind.T0 and m.t0_ns and not self.t0_reported:
                    self.t0_ns, self.t0_reported = m.t0_ns, True
            elif isinstance(m, PlantTruth):
                if self._truth(m):
                    return self.reason
            elif isinstance(m, ControllerTelemetry) and m.non_finite and self.t0_ns is not None \
                    and m.t_sample_ns >= self.t0_ns:
                self._stop(m.t_sample_ns, f"the law produced non-finite values (controller/telemetry seq {m.seq})")
                return self.reason
        return None

    def feed_truth(self, m: PlantTruth) -> str | None:
        """One truth sample (lockstep's hot path)."""
        if self.reason is None and self._truth(m):
            return self.reason
        return None

    def _truth(self, m: PlantTruth) -> bool:
        t0 = self.t0_ns
        # the error is judged against the controller's own origin (on the plant's clock, like the
        # truth): until it is reported, the orchestrator's start (another host's clock, possibly) is no
        # base for a verdict that stops the run
        if t0 is None or not self.t0_reported or m.t_sample_ns < t0:
            return False
        t_s = (m.t_sample_ns - t0) / 1e9
        d = np.asarray(m.q_rad, dtype=float) - self.reference.sample(t_s).q
        e = math.sqrt(d.dot(d))  # np.linalg.norm(d) (its 1-D 2-norm: sqrt of the dot), without its checks
        if math.isfinite(e) and e <= self.limit_rad:
            self.max_error_rad = max(self.max_error_rad, e)
            return False
        shown = f"{e:.4g} rad" if math.isfinite(e) else "non-finite"
        self._stop(m.t_sample_ns, f"‖e1‖ = {shown} > sim.divergence_error_rad = {self.limit_rad:g} rad "
                                  f"(plant/truth seq {m.seq})")
        return True

    def _stop(self, t_ns: int, what: str) -> None:
        assert self.t0_ns is not None
        self.t_ns = t_ns
        self.reason = f"{DIVERGENCE_PREFIX}{(t_ns - self.t0_ns) / 1e9:.3f} s: {what}; run stopped"


class SafeStop(BaseModel):
    """summary.json ``safe_stop`` (module docstring). Times in s since the run's start."""

    model_config = ConfigDict(frozen=True)
    divergence: str | None = None
    first_watchdog_trip_s: float | None = None
    first_watchdog_trip: str | None = None
    first_estop_s: float | None = None
    first_estop: str | None = None
    final_tau_applied_nm: list[float] | None = None
    final_truth_t_s: float | None = None


def safety_facts(data: RunData, t_start_ns: int | None, t_stop_ns: int | None,
                 failures: Iterable[str] = ()) -> SafeStop:
    """The safety facts of a run (module docstring)."""
    divergence = next((f for f in failures if f.startswith(DIVERGENCE_PREFIX)), None)
    trip: Event | None = None
    estop: Event | None = None
    if t_start_ns is not None:
        for m in data.of_type(Event):
            if m.node != Role.PLANT or not in_window(m.t_sample_ns, t_start_ns, t_stop_ns):
                continue
            if m.kind == EventKind.WATCHDOG and (trip is None or m.t_sample_ns < trip.t_sample_ns):
                trip = m
            elif (m.kind == EventKind.ESTOP and m.detail.startswith(ESTOP_LATCHED)
                  and (estop is None or m.t_sample_ns < estop.t_sample_ns)):
                estop = m
    last: PlantTruth | None = None
    for m in data.of_type(PlantTruth):
        if last is None or (m.t_sample_ns, m.seq) > (last.t_sample_ns, last.seq):
            last = m
    rel = (lambda t: None if t_start_ns is None else (t - t_start_ns) / 1e9)
    return SafeStop(
        divergence=divergence,
        first_watchdog_trip_s=None if trip is None else rel(trip.t_sample_ns),
        first_watchdog_trip=None if trip is None else trip.detail[:300],
        first_estop_s=None if estop is None else rel(estop.t_sample_ns),
        first_estop=None if estop is None else estop.detail[:300],
        final_tau_applied_nm=None if last is None else [float(x) for x in last.tau_applied_nm],
        final_truth_t_s=None if last is None else rel(last.t_sample_ns))
