"""Channel schemas: valid JSON Schema (metaschema), every recorded payload validates, Foxglove rules."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from harness.record import RecordingWriter
from harness.record.channels import CanFrameRecord, UndecodablePayload
from harness.record.foxglove import (
    FrameTransform,
    PoseInFrame,
    PosesInFrame,
    frame_transform,
    pose_in_frame,
    poses_in_frame,
)
from harness.record.schema import (
    DIALECT,
    foxglove_schema_problems,
    inline_refs,
    json_schema_of,
)
from harness.wire import TOPICS, encode
from tests.unit.harness.record.samples import steady_run, telemetry, truth

RIG = "rig0"
OWN_MODELS = (CanFrameRecord, UndecodablePayload, PoseInFrame, PosesInFrame, FrameTransform)
OWN_SAMPLES = (
    CanFrameRecord(t_bus_ns=1, arbitration_id=5, is_extended_id=False, dlc=1, data=[7], direction="rx"),
    CanFrameRecord(t_bus_ns=2, arbitration_id=0x110, is_extended_id=False, dlc=1, data=[0], direction="tx",
                   frame_index=3, cmd_seq=8),
    UndecodablePayload(stream="s", reason="schema", detail="d", size_bytes=1, payload_b64="AA=="),
    pose_in_frame([1.0, 2.0, 0.5], 3), poses_in_frame([(0.0, 0.0, 0.0)], 4), frame_transform([1.0, 2.0, 0.5], 5),
)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("schemas") / "run.mcap"
    with RecordingWriter(path, rig=RIG) as rec:
        for s in steady_run(25):
            rec.add_payload(s.stream, s.payload, s.t_recv_ns)
        rec.add_payload("sensors/wheels", b"garbage", 1)
        rec.add_can_frame(arbitration_id=0x101, data=b"\x01\x02", is_extended_id=False, direction="tx", t_recv_ns=2)
        rec.add_desired_path([(0.0, 0.0, 0.0), (1.0, 1.0, 0.7)], 3)
    return path


def test_every_channel_schema_is_valid_json_schema_and_every_payload_validates(recording: Path) -> None:
    with open(recording, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        validators = {}
        for cid, channel in summary.channels.items():
            schema = json.loads(summary.schemas[channel.schema_id].data)
            assert schema["$schema"] == DIALECT
            jsonschema.Draft202012Validator.check_schema(schema)  # against the 2020-12 metaschema
            validators[cid] = jsonschema.Draft202012Validator(schema)
        counted = 0
        for _, channel, message in reader.iter_messages():
            errors = list(validators[channel.id].iter_errors(json.loads(message.data)))
            assert not errors, (channel.topic, errors[0].message)
            counted += 1
    assert len(summary.channels) == 15  # 10 wire streams (2 of the clock exchange), undecodable, CAN, pose, tf, path
    assert counted == summary.statistics.message_count


def test_schemas_reject_what_the_models_reject() -> None:
    """The recorded schema is no looser than the model on what matters (types, required fields)."""
    v = jsonschema.Draft202012Validator(json_schema_of(type(truth(0))))
    good = json.loads(encode(truth(1)))
    assert v.is_valid(good)
    assert not v.is_valid({**good, "q_rad": "x"})
    assert not v.is_valid({k: x for k, x in good.items() if k != "seq"})
    assert not v.is_valid({**good, "extra_field": 1})


@pytest.mark.parametrize("model", [t.model for t in TOPICS] + list(OWN_MODELS), ids=lambda m: m.__name__)
def test_inlining_refs_keeps_the_meaning(model) -> None:  # type: ignore[no-untyped-def]
    original = model.model_json_schema()
    inlined = json_schema_of(model)
    assert "$ref" not in json.dumps(inlined) and "$defs" not in inlined
    samples = [json.loads(s.payload) for s in steady_run(12) if type(s.msg) is model]
    samples += [json.loads(m.model_dump_json(exclude_none=True)) for m in OWN_SAMPLES if type(m) is model]  # as written
    assert samples
    for doc in samples:
        assert jsonschema.Draft202012Validator(original).is_valid(doc)
        assert jsonschema.Draft202012Validator(inlined).is_valid(doc)
        broken = {**doc, next(iter(doc)): -1 if not isinstance(next(iter(doc.values())), int) else "x"}
        assert jsonschema.Draft202012Validator(original).is_valid(broken) == \
            jsonschema.Draft202012Validator(inlined).is_valid(broken)


def test_inline_refs_rejects_what_it_cannot_inline() -> None:
    with pytest.raises(ValueError, match="recursive"):
        inline_refs({"$defs": {"A": {"type": "object", "properties": {"a": {"$ref": "#/$defs/A"}}}},
                     "$ref": "#/$defs/A"})
    with pytest.raises(ValueError, match="only local"):
        inline_refs({"properties": {"a": {"$ref": "http://example.com/x.json"}}})


@pytest.mark.parametrize("model", OWN_MODELS, ids=lambda m: m.__name__)
def test_the_recorders_own_schemas_keep_to_foxglove_rules(model) -> None:  # type: ignore[no-untyped-def]
    assert foxglove_schema_problems(json_schema_of(model)) == []


@pytest.mark.parametrize("model", [t.model for t in TOPICS], ids=lambda m: m.__name__)
def test_every_wire_channel_keeps_to_foxglove_rules(model) -> None:  # type: ignore[no-untyped-def]
    """The wire schema (a None field absent, dictionaries with properties) is readable by Foxglove."""
    assert foxglove_schema_problems(json_schema_of(model)) == []


def test_the_foxglove_rule_check_names_what_breaks_them() -> None:
    """pydantic's own schemas of the wire models break Foxglove's rules (nullable anyOf, dictionaries):
    the check names them, so the wire schema is what makes the difference."""
    tele = foxglove_schema_problems(inline_refs(type(telemetry(0)).model_json_schema()))
    assert any(p.startswith("e_rad: anyOf") for p in tele)
    stats_model = next(t.model for t in TOPICS if t.name == "stats/*")
    stats = foxglove_schema_problems(inline_refs(stats_model.model_json_schema()))
    assert any(p.startswith("sent: an object needs") for p in stats)
    assert foxglove_schema_problems({"type": "object", "properties": {"a": {"$ref": "#/$defs/x"}}}) == [
        "<root>: contains $ref (Foxglove does not follow JSON references)"]
    assert foxglove_schema_problems({"type": "array"}) == ['<root>: must be "type": "object", got \'array\'']
    assert foxglove_schema_problems({"type": "object", "properties": {"a": {"type": "array", "items": {}}}}) == [
        "a[]: array items need one type string, got None"]


def test_none_is_absent_on_the_wire_and_the_schema_says_so() -> None:
    """A diverged sample (vectors None) and a law without ĉ: the payload has no null, validates
    against the recorded schema, and decodes back to the same message."""
    from harness.wire import decode
    from harness.wire.messages import ControllerTelemetry

    m = telemetry(3).model_copy(update={"e_rad": None, "tau_nm": None, "c_hat": None, "non_finite": True})
    payload = encode(m)
    assert b"null" not in payload and b'"e_rad"' not in payload
    v = jsonschema.Draft202012Validator(json_schema_of(ControllerTelemetry))
    assert v.is_valid(json.loads(payload))
    assert not v.is_valid({**json.loads(payload), "e_rad": None})  # an explicit null is not the wire's form
    assert decode(ControllerTelemetry, payload) == m


def test_every_nullable_wire_field_can_be_omitted() -> None:
    from pydantic import BaseModel

    from harness.wire.schema import check_omittable

    for t in TOPICS:
        check_omittable(t.model)  # nested RunInfo / RunEnd / HostInfo / ProcessInfo included

    class Bad(BaseModel):
        x: int | None

    with pytest.raises(ValueError, match="Bad.x: a nullable wire field needs the default None"):
        check_omittable(Bad)
