"""The robot side of the actuator path: saturation, a watchdog on the data behind the torque, and
zero torque on deactivate — pure, time passed in (integer ns), returning outcomes.

Rules (docs/distributed-spec.md, *Plant node*):

- A command is applied only if it answers a sensor sample this robot published recently
  (``record_sample``; its own time stamp echoed back, so a forged or future one cannot re-arm the
  watchdog — ``unknown_measurement``), is not older data than the held command's
  (``stale_measurement``) and its data is fresh: ``now − meas_t_sample_ns <= watchdog_ns``
  (``expired_measurement``).
- The held torque is saturated at ±``torque_limit_nm`` per axis.
- Watchdog on the *age of the data*: the held command expires at
  ``meas_t_sample_ns + watchdog_ns`` (t0 + watchdog_ns while nothing is held); then the torque is
  zero (``trip``) until a fresh valid command clears it. A late controller re-sending its held
  torque for one old measurement therefore cannot keep the robot driven.
- ``deactivate`` zeroes the torque and forgets the held command.

Used by the plant node (and by the emulator's CAN front); it never counts, logs or publishes:
the caller does, from the outcomes.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from controller.errors import ConfigError, PlantInputError
from controller.types import FloatArray

PUBLISHED_MEMORY = 1024
"""Sensor samples remembered for checking commands (5 s at 200 Hz, far beyond any watchdog)."""


class ActuatorReject(StrEnum):
    """Why the actuator refused a command (the values are wire reject reasons)."""

    STALE_MEASUREMENT = "stale_measurement"
    UNKNOWN_MEASUREMENT = "unknown_measurement"
    EXPIRED_MEASUREMENT = "expired_measurement"


@dataclass(frozen=True)
class Rejection:
    reason: ActuatorReject
    detail: str


@dataclass(frozen=True)
class HeldCommand:
    """The command acting now: its id (the command's seq), the measurement it answers."""

    cmd_id: int
    meas_seq: int
    meas_t_sample_ns: int


@dataclass(frozen=True)
class WatchdogTrip:
    """The watchdog zeroed the torque at ``at_ns``; ``last`` is the command that expired (if any)."""

    at_ns: int
    last: HeldCommand | None
    watchdog_ns: int

    def describe(self) -> str:
        last = "none" if self.last is None else f"cmd_seq={self.last.cmd_id}"
        return (f"no command on data fresher than {self.watchdog_ns} ns (last {last}); "
                f"torque zeroed at t_ns={self.at_ns}")


class Actuator:
    """State of the actuator path of one robot (see the module docstring)."""

    def __init__(self, n: int, torque_limit_nm: float, watchdog_ns: int, memory: int = PUBLISHED_MEMORY) -> None:
        if not (torque_limit_nm > 0.0 and np.isfinite(torque_limit_nm)):
            raise ConfigError("torque_limit_nm", torque_limit_nm, "actuator limit must be a finite number > 0 N·m")
        if watchdog_ns <= 0:
            raise ConfigError("watchdog_ns", watchdog_ns, "watchdog timeout must be > 0 ns")
        self.n = int(n)
        self.limit_nm = float(torque_limit_nm)
        self.watchdog_ns = int(watchdog_ns)
        self.memory = int(memory)
        self._published: OrderedDict[int, int] = OrderedDict()
        self.torque_nm: FloatArray = np.zeros(self.n)
        self.held: HeldCommand | None = None
        self.last_fresh_ns = 0
        self.tripped = False
        self.started = False

    # ------------------------------------------------------------------ inputs
    def record_sample(self, seq: int, t_sample_ns: int) -> None:
        """Remember a sensor sample this robot published (a command must answer one of them)."""
        self._published[seq] = t_sample_ns
        if len(self._published) > self.memory:
            self._published.popitem(last=False)

    def check(self, meas_seq: int, meas_t_sample_ns: int, now_ns: int,
              not_older_than_ns: int | None = None) -> Rejection | None:
        """None if a command answering (meas_seq, meas_t_sample_ns) may be applied at now_ns.

        not_older_than_ns: the reference data time (default: the held command's); a batch of
        commands passes the newest accepted one so far.
        """
        ref = not_older_than_ns if not_older_than_ns is not None else (
            -1 if self.held is None else self.held.meas_t_sample_ns)
        if meas_t_sample_ns < ref:
            return Rejection(ActuatorReject.STALE_MEASUREMENT, f"meas_t_sample_ns {meas_t_sample_ns} older than held {ref}")
        if self._published.get(meas_seq) != meas_t_sample_ns:
            return Rejection(ActuatorReject.UNKNOWN_MEASUREMENT,
                             f"(meas_seq {meas_seq}, meas_t_sample_ns {meas_t_sample_ns}) is not a sensor sample this "
                             "robot published recently")
        age = now_ns - meas_t_sample_ns
        if age > self.watchdog_ns:
            return Rejection(ActuatorReject.EXPIRED_MEASUREMENT, f"answers data {age} ns old > watchdog {self.watchdog_ns} ns")
        return None

    def saturate(self, tau_nm: FloatArray) -> FloatArray:
        """τ clipped to ±torque_limit_nm per axis (PlantInputError unless n finite numbers)."""
        tau = np.asarray(tau_nm, dtype=float)
        if tau.shape != (self.n,):
            raise PlantInputError(f"tau_nm={tau.tolist()!r}: must be {self.n} finite numbers (N·m)")
        lim = self.limit_nm
        values = tau.tolist()  # floats: the clip of a few values without numpy's per-call cost (in the loop)
        if not all(math.isfinite(v) for v in values):
            raise PlantInputError(f"tau_nm={values!r}: must be {self.n} finite numbers (N·m)")
        return np.array([min(max(v, -lim), lim) for v in values])

    def apply(self, tau_nm: FloatArray, cmd_id: int, meas_seq: int, meas_t_sample_ns: int) -> bool:
        """Hold a checked command from now on; its data time re-arms the watchdog. True if this
        cleared a trip (a recovery)."""
        self.torque_nm = self.saturate(tau_nm)
        self.held = HeldCommand(cmd_id, meas_seq, meas_t_sample_ns)
        self.last_fresh_ns = meas_t_sample_ns
        recovered = self.tripped
        self.tripped = False
        return recovered

    # ------------------------------------------------------------------ time
    def start(self, t0_ns: int) -> None:
        """The run starts: with nothing held, the watchdog counts from t0 (a command held from
        before start keeps its data's older age)."""
        self.started = True
        if self.held is None:
            self.last_fresh_ns = t0_ns

    def expiry_ns(self) -> int:
        """When the held data expires (the watchdog trips unless a fresh command arrives)."""
        return self.last_fresh_ns + self.watchdog_ns

    def due_trip(self, now_ns: int) -> bool:
        return self.started and not self.tripped and self.expiry_ns() < now_ns

    def trip(self, at_ns: int) -> WatchdogTrip:
        """Zero the torque (the watchdog expired at at_ns)."""
        self.tripped = True
        self.torque_nm = np.zeros(self.n)
        return WatchdogTrip(at_ns, self.held, self.watchdog_ns)

    @property
    def acting(self) -> HeldCommand | None:
        """The command whose torque acts now (None when tripped or nothing held)."""
        return None if self.tripped else self.held

    def deactivate(self) -> None:
        """Zero torque, nothing held (every way out of a run)."""
        self.torque_nm = np.zeros(self.n)
        self.held = None
