"""Encoding and strict decoding of wire messages (JSON, the models' own schema).

Decoding rejects invalid JSON, schema violations, NaN/inf and wrong dimensions with
``MessageRejected`` carrying a ``RejectReason`` (the per-topic counter key); nothing here trusts
a payload.
"""

from __future__ import annotations

import enum
import functools
import json
import types
import typing
from typing import Any, Literal, TypeVar, Union

from pydantic import BaseModel, ValidationError

from controller.errors import TransportError
from controller.types import on_release, sharing
from harness.wire.enums import RejectReason

M = TypeVar("M", bound=BaseModel)


class MessageRejected(TransportError):
    """A payload that must not be applied. ``reason`` is its RejectReason (a counter key)."""

    def __init__(self, reason: RejectReason, detail: str) -> None:
        self.reason = RejectReason(reason)
        super().__init__(f"{self.reason}: {detail}")


def encode(msg: BaseModel, keep: bool = False) -> bytes:
    """JSON bytes of a message; a field that is None is omitted, never ``null`` (its default is None:
    ``harness.wire.schema`` says why — the wire's JSON Schema then has one type per field).

    keep: the receivers are in this process (the in-memory bus of lockstep runs): ``decode`` of
    these bytes as the message's own model gives ``msg`` itself, not parsed again — for models
    whose JSON validates back to an equal message, field types included (``round_trips``): a
    message is validated when it is built, by the same schema that validates its JSON, and is
    frozen (a test holds every message of lockstep runs to it). Others (an Event carrying the
    scenario as free-form JSON, where a NaN would come back as null) are parsed as ever; and only
    inside ``controller.types.shared_in_process()``."""
    raw = msg.model_dump_json(exclude_none=True).encode("utf-8")
    if keep and sharing() and round_trips(type(msg)):
        if len(_SENT) >= DECODE_MEMO:
            _SENT.clear()
        _SENT[(type(msg), raw)] = msg
    return raw


@functools.cache
def round_trips(model: type[BaseModel]) -> bool:
    """Whether every valid message of ``model`` validates back from its JSON to an equal one with the
    same types: no free-form field (``object``/``Any``, whose values JSON can change: NaN -> null,
    tuples -> lists), floats only in models that refuse NaN and ±inf (``allow_inf_nan=False``:
    JSON has no such numbers), a nullable field only with the default None (``encode`` omits None),
    other leaves only int, str, bool and enums, nested models (in containers too) included. (An int
    of more than 4300 digits would not parse back: no producer writes one.)"""
    return _round_trips(model, set())


def _round_trips(model: type[BaseModel], seen: set[type]) -> bool:
    if model in seen:
        return True
    seen.add(model)
    finite = model.model_config.get("allow_inf_nan", True) is False
    for f in model.model_fields.values():
        nullable = type(None) in typing.get_args(f.annotation)
        if (nullable and f.default is not None) or not _exact(f.annotation, finite, seen):
            return False
    return True


def _exact(tp: Any, finite: bool, seen: set[type]) -> bool:
    if tp is Any or tp is object:
        return False
    if tp is float:
        return finite
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return _round_trips(tp, seen)
    origin = typing.get_origin(tp)
    if origin is Literal:
        return True
    if origin is None:
        return tp in (int, str, bool, type(None), None) or (isinstance(tp, type) and issubclass(tp, enum.Enum))
    if origin in (list, tuple, dict, Union, types.UnionType, typing.Annotated):
        args = typing.get_args(tp)
        return all(_exact(a, finite, seen) for a in (args[:1] if origin is typing.Annotated else args)
                   if a is not Ellipsis)
    return False


_VECTOR_FIELDS: dict[str, tuple[str, ...]] = {
    "WheelSensors": ("q_rad", "ticks"),
    "TorqueCommand": ("tau_nm",),
    "PlantTruth": ("q_rad", "qdot_rad_s", "tau_applied_nm"),
}
"""Vector fields whose length must equal the plant dimension n (checked when n is given)."""


DECODE_MEMO = 1024
"""Payloads whose decoded message is kept (least recently used first out): see ``decode``."""


def decode(model: type[M], payload: bytes | bytearray | memoryview, n: int | None = None) -> M:
    """Parse and validate a payload; raise MessageRejected(reason, detail) on any problem.

    n: expected dimension of the vector fields (q_rad, tau_nm, …), checked when given.

    The valid payload takes the fast path (pydantic-core parses and validates the JSON in one
    pass); anything it refuses is parsed again the slow way (``json.loads``, then validation), only
    to name the reason — so the outcome and the reason are those of the slow path alone.

    Inside ``controller.types.shared_in_process()`` (a lockstep run: every node, the collector and
    the bus in one process) the same bytes decoded as the same model again give the same message object (the
    last ``DECODE_MEMO`` valid payloads are kept; a rejected one is parsed again each time): every
    subscriber of a put gets its one payload, and bytes encoded with ``keep`` give the sender's
    message without a parse. Messages are frozen; their lists are shared and read-only. Outside it
    (a node's own process, the orchestrator: each payload decoded once) nothing is kept: the kept
    messages lived long enough for the cyclic GC to walk them, and collections of 1.6 ms stalled a
    1 kHz controller.
    """
    raw = bytes(payload)
    msg = _parse(model, raw) if sharing() else _parse_once(model, raw)
    if n is not None:
        for name in _VECTOR_FIELDS.get(model.__name__, ()):
            v = getattr(msg, name)
            if v is not None and len(v) != n:
                raise MessageRejected(RejectReason.DIMENSION, f"{name} has {len(v)} entries, expected {n}")
    return msg


def forget_decoded() -> None:
    """Drop the kept decoded messages (``decode``)."""
    _parse.cache_clear()
    _SENT.clear()


on_release(forget_decoded)


_SENT: dict[tuple[type[BaseModel], bytes], BaseModel] = {}
"""Messages encoded with ``keep`` and not decoded yet, by (model, payload): the first decode takes
its message from here (then ``_parse`` keeps it). Emptied when it outgrows ``DECODE_MEMO`` (puts
nobody decoded, e.g. lost in a link): those payloads are then parsed, as without ``keep``."""


def _parse_once(model: type[M], raw: bytes) -> M:
    sent = _SENT.pop((model, raw), None)
    if sent is not None:
        return sent  # type: ignore[return-value]
    try:
        msg = model.model_validate_json(raw)
    except ValueError:  # ValidationError (and anything else the fast parser refuses): classify below
        msg = _decode_slow(model, raw)
    if b"\\u" in raw:  # an escape: a lone surrogate (\ud800) parses, but no JSON or UTF-8 can hold it again
        try:
            msg.model_dump_json()
        except ValueError:
            raise MessageRejected(RejectReason.SCHEMA, "a string holds a lone UTF-16 surrogate (a \\udXXX escape "
                                  "without its pair): it cannot be written again (summary, recording)") from None
    return msg


_parse = functools.lru_cache(maxsize=DECODE_MEMO)(_parse_once)


def _decode_slow(model: type[M], raw: bytes) -> M:
    """json.loads, then validation: the reference path that names why a payload is rejected."""
    try:
        obj: Any = json.loads(raw)
    except ValueError as exc:  # not UTF-8, not JSON, or an integer of more digits than Python converts
        raise MessageRejected(RejectReason.INVALID_JSON, str(exc)[:120]) from None
    except RecursionError:  # e.g. b"[" * 100000: json.loads recurses once per level
        raise MessageRejected(RejectReason.INVALID_JSON, "nested too deeply to parse") from None
    if not isinstance(obj, dict):
        raise MessageRejected(RejectReason.SCHEMA, f"top level must be an object, got {type(obj).__name__}")
    try:
        msg = model.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        reason = RejectReason.NON_FINITE if "finite" in str(first.get("msg", "")) else RejectReason.SCHEMA
        raise MessageRejected(reason, f"{loc}: {first.get('msg')}") from None
    return msg
