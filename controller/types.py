"""Small value types shared by laws, plants, references and the harness, and the process-wide switch of
the caches a lockstep run shares (``shared_in_process``)."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, get_args

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ModelWrapValidatorHandler, ValidationError, model_validator

from controller.errors import ConfigError, config_error_from_validation

FloatArray = NDArray[np.float64]


class ValidatedModel(BaseModel):
    """A frozen pydantic model whose construction raises one ``ConfigError`` naming every problem.

    Field errors and the ConfigErrors of nested validators are collected by pydantic with their
    locations and reported together, by full dotted name (``controller.tarc.alpha``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise config_error_from_validation(exc, keys_at=type(self).keys_at) from None

    @classmethod
    def keys_at(cls, loc: tuple[object, ...]) -> list[str] | None:
        """The keys of the model at ``loc`` below this one (through nested models and lists of them);
        None where no single model lies there."""
        model: type[BaseModel] = cls
        for part in loc:
            if isinstance(part, int):
                continue  # an item of a list of models
            f = model.model_fields.get(str(part))
            if f is None:
                return None
            nested = [t for t in _types_in(f.annotation) if isinstance(t, type) and issubclass(t, BaseModel)]
            if len(nested) != 1:
                return None
            model = nested[0]
        return sorted(model.model_fields)

    @model_validator(mode="wrap")
    @classmethod
    def _no_booleans_for_numbers(cls, data: Any, handler: ModelWrapValidatorHandler[Any]) -> Any:
        """A boolean where a field takes numbers and no boolean (``h_s = true``) is refused: pydantic's lax
        mode would read it as 1 or 0, a value nobody wrote; so is a string where a field takes numbers and
        no string (``k1 = "25"``), which it would read as 25.0. Named beside every other problem of the
        model (its fields are validated all the same)."""
        problems: list[ConfigError] = []
        if isinstance(data, dict):
            for name, value in data.items():
                f = cls.model_fields.get(name) if isinstance(name, str) else None
                if f is None:
                    continue
                for wrong, word in ((bool, "a boolean"), (str, "a string")):  # bool first: a bool is no str anyway
                    if _holds(value, wrong) and _numbers_without(f.annotation, wrong):
                        problems.append(ConfigError(name, value, f"must be a number (or numbers), not {word}"))
                        break
        if not problems:
            return handler(data)
        try:
            handler(data)
        except ValidationError as exc:
            other = config_error_from_validation(exc, keys_at=cls.keys_at)
            problems += [ConfigError(n, v, r) for n, v, r in other.problems if n not in {p.name for p in problems}]
        raise ConfigError.collect(problems)


def _types_in(annotation: object) -> set[object]:
    """Every type an annotation names, through unions, Optional and containers."""
    args = get_args(annotation)
    if not args:
        return {annotation}
    out: set[object] = set()
    for a in args:
        out |= _types_in(a)
    return out


def _numbers_without(annotation: object, wrong: type) -> bool:
    """A field of numbers that takes no ``wrong`` (bool, or str: neither ``str`` nor a string literal
    such as "nominal")."""
    types = _types_in(annotation)
    takes_it = wrong in types or (wrong is str and any(isinstance(t, str) for t in types))
    return bool(types & {int, float}) and not takes_it and Any not in types


def _holds(value: Any, wrong: type) -> bool:
    """``value`` is a ``wrong``, or a list or tuple holding one (nested too)."""
    if isinstance(value, (list, tuple)):
        return any(_holds(v, wrong) for v in value)
    return isinstance(value, wrong)


@dataclass(frozen=True)
class RefSample:
    """Desired trajectory at one instant: q^d, q̇^d, q̈^d (each shape n, SI units: rad, rad/s, rad/s²)."""

    q: FloatArray
    qd: FloatArray
    qdd: FloatArray


@dataclass(frozen=True)
class LawTelemetry:
    """What a law exposes after each step, for telemetry and tests (all shape n unless stated).

    e: tracking error e1 = q - q^d; edot_hat: estimated error rate;
    qdot_hat, qddot_hat: derivative estimates used by the law; s: sliding variable
    (None for laws without one); c_hat: adaptive switching gain (scalar, None if not adaptive);
    du: switching term Δu (None if none); tau_nm: torque commanded (after the law's own limit).
    """

    e: FloatArray
    edot_hat: FloatArray
    qdot_hat: FloatArray
    qddot_hat: FloatArray
    tau_nm: FloatArray
    s: FloatArray | None = None
    c_hat: float | None = None
    du: FloatArray | None = None
    extra: dict[str, float] = field(default_factory=dict)


class ControlLaw(Protocol):
    """A pure control law: frozen config, explicit state, time passed in, no I/O, no clocks.

    ``step`` is called once per sampling instant, k*h, with the measured (quantised) positions
    only; it returns the torque command (shape n, N·m) to hold until the next sample.
    """

    name: str

    def reset(self) -> None: ...

    def step(self, t_s: float, q_measured: FloatArray, ref: RefSample) -> FloatArray: ...

    def checkpoint(self) -> Callable[[], None]:
        """An undo for the one step taken after it: calling it puts the law back in the state it has
        now, as if that step had not been taken (bit for bit: later steps give what they would have)."""
        ...

    @property
    def telemetry(self) -> LawTelemetry: ...


class Reference(Protocol):
    """A desired trajectory generator: q^d(t), q̇^d(t), q̈^d(t), mutually consistent."""

    n: int

    def sample(self, t_s: float) -> RefSample: ...


# ------------------------------------------------------------------ caches a lockstep run shares
# One process-wide switch for the caches that pay only when several consumers in one process use
# the same results: a lockstep run, whose nodes, collector and evaluation share one process (the
# codec's decoded messages, a reference's samples). In a node's own process each result is used once,
# and kept objects only live long enough for the cyclic GC to walk them (collections of 0.8–1.7 ms
# in a 1 kHz controller), so the caches keep nothing there.
#
# ``shared_in_process()`` turns the switch on while inside (nested and threaded holders count: a Dask
# worker runs lockstep cells in threads); when the last holder leaves, every cache registered with
# ``on_release`` drops what it kept. ``sharing()``: whether the switch is on now.

_holders = 0
_lock = threading.Lock()
_releases: list[Callable[[], None]] = []


def sharing() -> bool:
    """Whether results may be kept for other consumers in this process (a lockstep run is on)."""
    return _holders > 0


def on_release(drop: Callable[[], None]) -> Callable[[], None]:
    """Register a cache's ``drop`` (called when the last holder of ``shared_in_process`` leaves)."""
    _releases.append(drop)
    return drop


@contextlib.contextmanager
def shared_in_process() -> Iterator[None]:
    """Keep shared results while inside (module docstring)."""
    global _holders
    with _lock:
        _holders += 1
    try:
        yield
    finally:
        with _lock:
            _holders -= 1
            if _holders == 0:
                for drop in _releases:
                    drop()
