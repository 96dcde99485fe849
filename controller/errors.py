"""One root error type for the whole project, with subclasses by phase.

Lives in ``controller`` because that is the lowest layer: every other package may import it,
and it imports nothing. Messages name the offending value and the rule it broke.
"""

from __future__ import annotations

from collections.abc import Callable


class TarcHilError(Exception):
    """Root of every error raised on purpose by tarc-hil."""


def _plain(value: object) -> object:
    """The value as shown in messages: -0.0 as 0.0 (inside lists, tuples and dicts too)."""
    if isinstance(value, float) and value == 0.0:
        return 0.0
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_plain(v) for v in value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


class ConfigError(TarcHilError, ValueError):
    """A configuration value breaks a rule (raised while configuring, before anything runs).

    ``problems`` lists every (name, value, rule) found in one check (``ConfigError.collect``);
    the message names each value and its rule, separated by "; ". It is a ValueError so that
    pydantic collects it from nested validators with the field's location (``ValidatedModel``
    turns the collected errors back into one ConfigError naming every problem by its full path).
    """

    def __init__(self, name: str, value: object, rule: str) -> None:
        self.name = name
        self.value = value
        self.rule = rule
        self.problems: list[tuple[str, object, str]] = [(name, value, rule)]
        super().__init__(self._text())

    def _text(self) -> str:
        return "; ".join(f"{n}={_plain(v)!r}: {r}" for n, v, r in self.problems)

    @classmethod
    def collect(cls, errors: "list[ConfigError]") -> "ConfigError":
        """One error carrying every problem of ``errors`` (which must not be empty)."""
        first = errors[0]
        out = cls(first.name, first.value, first.rule)
        out.problems = [p for e in errors for p in e.problems]
        out.args = (out._text(),)
        return out

    def __str__(self) -> str:
        return self._text()


_UNION_TAGS = ("float", "int", "str", "bool", "none", "list[", "tuple[", "dict[", "literal[", "function-", "lax-",
               "json-or-python", "union[", "nullable[", "is-instance[")


def empty_path(flag: str, value: object, instead: str) -> ConfigError | None:
    """The refusal of an empty path given for ``flag`` (``Path("")`` is the current directory: an unset
    "$OUT" would write there unasked), None for any other value; ``instead``: what to do or what it
    would have done (e.g. "omit --out for runs/<UTC timestamp>-<rig>")."""
    if value != "":
        return None
    return ConfigError(flag, "", f"must name a directory (it is empty; {instead})")


def _clean_loc(loc: tuple[object, ...]) -> str:
    """'controller.k1.float' -> 'controller.k1': drop pydantic's union-member tags from a location."""
    parts = [str(p) for p in loc if not (isinstance(p, str) and p.startswith(_UNION_TAGS))]
    return ".".join(parts)


def config_error_from_validation(exc: Exception, where: str = "",
                                 keys_at: Callable[[tuple[object, ...]], list[str] | None] | None = None) -> ConfigError:
    """Turn a pydantic ``ValidationError`` into one ConfigError naming every field, value and rule.

    A ConfigError raised by a nested validator keeps its own names, prefixed with the location of
    the model that raised it (``controller.tarc`` + ``alpha``). Union members that fail the same
    field are reported once. ``where`` prefixes every name (e.g. a file's role). ``keys_at``: the
    keys a model takes at a location (``ValidatedModel`` walks its own fields), named in the rule of an
    unknown key.
    """
    errors = getattr(exc, "errors", None)
    if not callable(errors):
        return ConfigError(where or "config", None, str(exc))
    found: list[ConfigError] = []
    seen: set[str] = set()

    def add(name: str, value: object, rule: str) -> None:
        full = ".".join(p for p in (where, name) if p) or "config"
        if full not in seen:
            seen.add(full)
            found.append(ConfigError(full, value, rule))

    for err in errors():
        loc = _clean_loc(tuple(err.get("loc", ())))
        inner = (err.get("ctx") or {}).get("error")
        if isinstance(inner, ConfigError):
            for name, value, rule in inner.problems:
                add(name if not loc or name.startswith(loc + ".") else f"{loc}.{name}", value, rule)
        elif isinstance(inner, ValueError):  # a validator's own rule, without pydantic's "Value error, " prefix
            add(loc, err.get("input"), str(inner))
        elif err.get("type") == "extra_forbidden":
            known = keys_at(tuple(err.get("loc", ()))[:-1]) if keys_at is not None else None
            add(loc, err.get("input"), "unknown key" + (f": the keys here are {', '.join(known)}" if known else ""))
        elif err.get("type") == "model_type":
            add(loc, err.get("input"), "must be a table of settings (a TOML [section] or {key = value}), "
                                       "not a single value")
        else:
            add(loc, err.get("input"), str(err.get("msg")))
    return ConfigError.collect(found) if found else ConfigError(where or "config", None, str(exc))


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
