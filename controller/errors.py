"""One root error type for the whole project, with subclasses by phase.

Lives in ``controller`` because that is the lowest layer: every other package may import it,
and it imports nothing. Messages name the offending value and the rule it broke.
"""

from __future__ import annotations


class TarcHilError(Exception):
    """Root of every error raised on purpose by tarc-hil."""


class ConfigError(TarcHilError):
    """A configuration value breaks a rule (raised while configuring, before anything runs)."""

    def __init__(self, name: str, value: object, rule: str) -> None:
        self.name = name
        self.value = value
        self.rule = rule
        super().__init__(f"{name}={value!r}: {rule}")


def config_error_from_validation(exc: Exception, where: str) -> ConfigError:
    """Turn a pydantic ``ValidationError`` into one ConfigError naming field, value and rule."""
    errors = getattr(exc, "errors", None)
    if callable(errors):
        first = errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ())) or where
        name = f"{where}.{loc}" if where and loc != where else loc
        return ConfigError(name, first.get("input"), str(first.get("msg")))
    return ConfigError(where, None, str(exc))


class EstimationError(TarcHilError):
    """Input to an estimator breaks its preconditions (times not increasing, too few samples)."""


class TransportError(TarcHilError):
    """Zenoh session, publication or subscription failed, or a message was malformed."""


class BusError(TarcHilError):
    """CAN bus set-up or operation failed, or a frame was malformed."""


class RecordingError(TarcHilError):
    """Writing or reading an MCAP recording failed."""


class SupervisionError(TarcHilError):
    """A supervised node died, hung or failed to become ready."""


class PlantInputError(TarcHilError):
    """A plant was driven with bad runtime input (non-finite or wrong-shape torque, bad step)."""
