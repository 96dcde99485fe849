"""Wire messages: round trips, strict rejection with reasons, fuzzing (hypothesis)."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.wire import (
    TOPICS,
    MessageRejected,
    FUTURE_TOLERANCE_NS,
    SeqGuard,
    TorqueCommand,
    WheelSensors,
    decode,
    encode,
    check_not_future,
    key,
)
TOPIC_MODELS = {t.name: t.model for t in TOPICS if not t.name.endswith("/*")}


def cmd(**kw: object) -> dict:
    base = {"seq": 3, "t_sample_ns": 10, "t_pub_ns": 12, "tau_nm": [0.5, -0.25], "meas_seq": 2, "meas_t_sample_ns": 9}
    base.update(kw)
    return base


def test_round_trip_every_topic_model_has_a_schema() -> None:
    m = TorqueCommand(**cmd())
    assert decode(TorqueCommand, encode(m), n=2) == m
    for model in TOPIC_MODELS.values():
        schema = model.model_json_schema()
        assert {"seq", "t_sample_ns", "t_pub_ns"} <= set(schema["properties"])


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"{not json", "invalid_json"),
        (b"\xff\xfe", "invalid_json"),
        (b"[1, 2]", "schema"),
        (json.dumps(cmd(tau_nm="x")).encode(), "schema"),
        (json.dumps(cmd(seq=-1)).encode(), "schema"),
        (json.dumps({**cmd(), "extra": 1}).encode(), "schema"),
        (json.dumps(cmd(tau_nm=[1.0])).encode(), "dimension"),
        (json.dumps(cmd(tau_nm=[1.0, 2.0, 3.0])).encode(), "dimension"),
        (b'{"seq":0,"t_sample_ns":1,"t_pub_ns":2,"tau_nm":[NaN,1.0],"meas_seq":0,"meas_t_sample_ns":1}', "non_finite"),
        (b'{"seq":0,"t_sample_ns":1,"t_pub_ns":2,"tau_nm":[Infinity,1.0],"meas_seq":0,"meas_t_sample_ns":1}', "non_finite"),
    ],
)
def test_rejections_carry_a_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(MessageRejected) as info:
        decode(TorqueCommand, payload, n=2)
    assert info.value.reason == reason


def test_seq_guard_counts_losses_and_rejects_stale() -> None:
    g = SeqGuard()
    assert g.check(0) == 0
    assert g.check(1) == 0
    assert g.check(4) == 2
    for stale in (4, 3, 0):
        with pytest.raises(MessageRejected) as info:
            g.check(stale)
        assert info.value.reason == "stale_seq"
    assert g.check(5) == 0
    assert g.resyncs == 0


def test_seq_guard_never_accepts_a_poisoned_jump() -> None:
    """One schema-valid seq = 10**15 is rejected and honest traffic goes on."""
    g = SeqGuard(resync_after=10, max_gap=1000)
    for s in range(5):
        g.check(s)
    with pytest.raises(MessageRejected) as info:
        g.check(10**15)
    assert info.value.reason == "seq_jump"
    assert g.check(5) == 0 and g.last_seq == 5


def test_seq_guard_poison_every_eleventh_message_never_locks_out() -> None:
    g = SeqGuard(resync_after=10, max_gap=1000)
    accepted = 0
    for s in range(1000):
        if s % 11 == 10:
            with pytest.raises(MessageRejected):
                g.check(10**15 + s)
        else:
            g.check(s)
            accepted += 1
    assert accepted == 1000 - 1000 // 11 and g.resyncs == 0


def test_seq_guard_replays_of_an_old_seq_never_resync() -> None:
    g = SeqGuard(resync_after=3)
    for s in range(100):
        g.check(s)
    for _ in range(20):
        with pytest.raises(MessageRejected):
            g.check(5)
    assert g.resyncs == 0 and g.last_seq == 99


def test_seq_guard_first_message_poisoned_then_honest_sequence_resyncs() -> None:
    g = SeqGuard(resync_after=10)
    g.check(10**15)  # nothing to compare the very first message with
    outcomes = []
    for s in range(12):
        try:
            g.check(s)
            outcomes.append("ok")
        except MessageRejected:
            outcomes.append("rejected")
    assert outcomes == ["rejected"] * 9 + ["ok"] * 3 and g.resyncs == 1 and g.last_seq == 11


def test_seq_guard_recovers_from_a_restarted_publisher() -> None:
    g = SeqGuard(resync_after=3)
    for s in range(100):
        g.check(s)
    outcomes = []
    for s in range(6):  # the publisher restarted: seq from 0 again
        try:
            g.check(s)
            outcomes.append(("ok", g.resynced))
        except MessageRejected:
            outcomes.append(("stale", False))
    assert outcomes == [("stale", False)] * 2 + [("ok", True), ("ok", False), ("ok", False), ("ok", False)]
    assert g.last_seq == 5


def test_seq_guard_run_of_stale_is_reset_by_a_valid_message() -> None:
    g = SeqGuard(resync_after=2)
    g.check(10)
    for k in range(3):  # interleaved increasing stale/valid: never resyncs, every stale one rejected
        with pytest.raises(MessageRejected):
            g.check(k)
        g.check(g.last_seq + 1)  # type: ignore[operator]
    assert g.resyncs == 0
    with pytest.raises(ValueError):
        SeqGuard(resync_after=0)


def test_future_timestamps_are_rejected() -> None:
    now = 5_000_000_000
    ok = TorqueCommand(**cmd(t_sample_ns=now + FUTURE_TOLERANCE_NS, meas_t_sample_ns=now + FUTURE_TOLERANCE_NS))
    check_not_future(ok, now)
    for bad in (cmd(t_sample_ns=now + FUTURE_TOLERANCE_NS + 1), cmd(meas_t_sample_ns=10**18)):
        with pytest.raises(MessageRejected) as info:
            check_not_future(TorqueCommand(**bad), now)
        assert info.value.reason == "future_timestamp"
    m = WheelSensors(seq=0, t_sample_ns=now, t_pub_ns=now, q_rad=[0.0, 0.0], ticks=[0, 0])
    check_not_future(m, now)
    with pytest.raises(MessageRejected):  # the sender's clock runs 2 s behind: offset maps it
        check_not_future(m, now, offset_ns=2 * FUTURE_TOLERANCE_NS)


def test_key_namespaces_by_rig() -> None:
    assert key("rigA", "sensors/wheels") == "hil/rigA/sensors/wheels"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_bytes_never_crash(payload: bytes) -> None:
    try:
        msg = decode(TorqueCommand, payload, n=2)
    except MessageRejected:
        return
    assert len(msg.tau_nm) == 2 and all(math.isfinite(x) for x in msg.tau_nm)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.fixed_dictionaries({k: json_values for k in ("seq", "t_sample_ns", "t_pub_ns", "q_rad", "ticks")}))
def test_fuzz_near_schema_accepts_only_valid(obj: dict) -> None:
    payload = json.dumps(obj, allow_nan=True).encode()
    try:
        msg = decode(WheelSensors, payload, n=2)
    except MessageRejected as exc:
        assert exc.reason in {"invalid_json", "schema", "non_finite", "dimension"}
        return
    assert msg.seq >= 0 and len(msg.q_rad) == 2 and all(math.isfinite(x) for x in msg.q_rad)


def test_decode_keeps_the_message_of_equal_bytes_and_still_checks_each_call() -> None:
    """Inside shared_in_process() the same bytes decoded as the same model give the same (frozen)
    message object; the dimension check runs on every call, a rejected payload is rejected every
    time, another model parses anew; outside it nothing is kept (and leaving it drops what was)."""
    from controller.types import shared_in_process
    from harness.wire import codec
    from harness.wire.messages import PlantTruth

    data = encode(TorqueCommand.model_validate(cmd(seq=123456)))
    assert decode(TorqueCommand, data) is not decode(TorqueCommand, data)  # a node's own process: parsed each time
    with shared_in_process():
        a = decode(TorqueCommand, data, 2)
        b = decode(TorqueCommand, bytes(bytearray(data)), 2)  # equal bytes, another object
        assert a is b and a.tau_nm == [0.5, -0.25]
        with pytest.raises(MessageRejected) as exc:
            decode(TorqueCommand, data, 3)
        assert exc.value.reason == "dimension"
        bad = json.dumps(cmd(seq=123457, tau_nm=["x", 0.0])).encode()
        for _ in range(2):
            with pytest.raises(MessageRejected) as exc:
                decode(TorqueCommand, bad)
            assert exc.value.reason == "schema"
        with pytest.raises(MessageRejected):
            decode(PlantTruth, data)  # the kept TorqueCommand is no PlantTruth
        with shared_in_process():  # nested (threads of one process: counted)
            pass
        assert decode(TorqueCommand, data) is decode(TorqueCommand, data)
    assert codec._parse.cache_info().currsize == 0


def test_encode_with_keep_hands_decode_the_senders_message_and_stays_bounded() -> None:
    """keep: decode of those bytes as the message's own model is the sender's message, unparsed (the
    dimension check still runs); as another model it is parsed (and rejected) as ever; messages kept
    and never decoded do not pile up beyond DECODE_MEMO."""
    from controller.types import shared_in_process
    from harness.wire import codec
    from harness.wire.messages import PlantTruth

    codec.forget_decoded()
    sent = TorqueCommand.model_validate(cmd(seq=223456))
    data = encode(sent, keep=True)
    assert decode(TorqueCommand, data) is not sent  # outside shared_in_process(): nothing kept
    with shared_in_process():
        data = encode(sent, keep=True)
        assert decode(TorqueCommand, data, 2) is sent and decode(TorqueCommand, data) is sent
        with pytest.raises(MessageRejected) as exc:
            decode(TorqueCommand, data, 3)
        assert exc.value.reason == "dimension"
        with pytest.raises(MessageRejected):
            decode(PlantTruth, data)
        plain = TorqueCommand.model_validate(cmd(seq=223457))
        assert decode(TorqueCommand, encode(plain)) is not plain  # without keep: parsed
        for seq in range(codec.DECODE_MEMO + 10):
            encode(TorqueCommand.model_validate(cmd(seq=300000 + seq)), keep=True)
        assert len(codec._SENT) <= codec.DECODE_MEMO
        codec.forget_decoded()
        assert not codec._SENT


def test_round_trips_names_the_models_whose_json_validates_back_to_the_same_message() -> None:
    from typing import Any

    from pydantic import BaseModel, ConfigDict

    from harness.wire import codec

    strict = ConfigDict(frozen=True, allow_inf_nan=False)

    class Finite(BaseModel):
        model_config = strict
        x: list[float]
        k: dict[str, int] | None = None

    class Loose(BaseModel):  # NaN would be dumped as null
        model_config = ConfigDict(frozen=True)
        x: float

    class Free(BaseModel):
        model_config = strict
        d: dict[str, object]

    class Anything(BaseModel):
        model_config = strict
        a: Any

    class Nested(BaseModel):
        model_config = strict
        inner: Loose | None = None

    class NoneNotDefault(BaseModel):  # None is omitted from the JSON: it would come back as 3
        model_config = strict
        k: int | None = 3

    class InList(BaseModel):  # the nested model's None default, found inside a container
        model_config = strict
        subs: list[NoneNotDefault] | None = None

    class Raw(BaseModel):
        model_config = strict
        b: bytes

    assert codec.round_trips(Finite) and codec.round_trips(TorqueCommand)
    assert not any(codec.round_trips(m) for m in (Loose, Free, Anything, Nested, NoneNotDefault, InList, Raw))
    codec.forget_decoded()
    data = encode(Loose(x=1.0), keep=True)
    assert not codec._SENT and decode(Loose, data) == Loose(x=1.0)  # kept only where it round-trips


def test_a_lone_surrogate_or_an_integer_too_long_to_convert_is_rejected_not_raised() -> None:
    """A \\udXXX escape without its pair parses but cannot be written again (the summary, a
    recording): rejected as schema; a surrogate pair is a character like any other. An integer of
    more than 4300 digits is refused by both parsers: invalid_json, never a bare ValueError out of a
    node's callback."""
    from harness.wire.messages import NodeStats

    lone = b'{"node":"\\ud800x","seq":0,"t_sample_ns":0,"t_pub_ns":0}'
    with pytest.raises(MessageRejected) as exc:
        decode(NodeStats, lone)
    assert exc.value.reason == "schema" and "surrogate" in str(exc.value)
    pair = decode(NodeStats, b'{"node":"\\ud83d\\ude00","seq":0,"t_sample_ns":0,"t_pub_ns":0}')
    assert pair.node == "\U0001F600" and "\U0001F600" in pair.model_dump_json()
    huge = b'{"seq":1' + b"0" * 4300 + b',"t_sample_ns":0,"t_pub_ns":0,"q_rad":[],"ticks":[]}'
    with pytest.raises(MessageRejected) as exc:
        decode(WheelSensors, huge)
    assert exc.value.reason == "invalid_json" and "4300" in str(exc.value)
