"""What a recording holds besides the wire messages: stream names, the recorder's own records.

Channels of ``run.mcap`` (topic = ``hil/<rig>/<stream>``, message encoding ``json``, schema
encoding ``jsonschema``):

- one per wire stream (``sensors/wheels``, ``stats/plant``, …): the payload bytes as received,
  schema ``tarc_hil.<Model>`` generated from the ``harness.wire`` model;
- ``recorder/undecodable``: every payload that did not decode (or arrived on a stream no topic
  names), base64 inside an ``UndecodablePayload`` with the stream and the reason;
- ``can/frames``: CAN frames (``CanFrameRecord``), with decoded signals when a decoder is given;
- ``foxglove/pose``, ``foxglove/tf``, ``foxglove/desired_path``: the robot pose and the desired
  path in Foxglove's well-known schemas (``harness.record.foxglove``).

Metadata records (``METADATA_*``) and attachments complete the file.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

FORMAT = "tarc-hil-recording/2"
"""Value of ``format`` in the ``tarc_hil.recording`` metadata record (bumped on a breaking change)."""

SCHEMA_PREFIX = "tarc_hil."
"""Schema names of the project's own models: ``tarc_hil.WheelSensors``, ``tarc_hil.CanFrameRecord``."""

UNDECODABLE = "recorder/undecodable"
CAN_FRAMES = "can/frames"
FOXGLOVE_POSE = "foxglove/pose"
FOXGLOVE_TF = "foxglove/tf"
FOXGLOVE_PATH = "foxglove/desired_path"
RESERVED_STREAMS: tuple[str, ...] = (UNDECODABLE, CAN_FRAMES, FOXGLOVE_POSE, FOXGLOVE_TF, FOXGLOVE_PATH)
"""Streams the recorder writes itself; a wire payload arriving on one is recorded as undecodable."""

METADATA_RECORDING = "tarc_hil.recording"
METADATA_RUN = "tarc_hil.run"
METADATA_SCENARIO = "tarc_hil.scenario"
METADATA_THEORY = "tarc_hil.theory"
METADATA_PACKAGES = "tarc_hil.packages"
METADATA_HOST = "tarc_hil.host"

UNKNOWN_STREAM = "unknown_stream"
RESERVED_STREAM = "reserved_stream"
"""Reasons of an UndecodablePayload besides the codec's ``RejectReason`` values."""

_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class UndecodablePayload(BaseModel):
    """recorder/undecodable: a payload that did not decode, kept byte for byte (base64)."""

    model_config = _STRICT
    stream: str = Field(description="the stream it arrived on, relative to hil/<rig>/")
    reason: str = Field(description="harness.wire.RejectReason value, unknown_stream or reserved_stream")
    detail: str = Field(description="what was wrong, as the codec said it")
    size_bytes: int = Field(ge=0)
    payload_b64: str = Field(description="the payload as received", json_schema_extra={"contentEncoding": "base64"})


class CanSignal(BaseModel):
    """One decoded signal of a CAN frame (numeric: an enumerated signal as its raw number)."""

    model_config = _STRICT
    name: str
    value: float


class CanFrameRecord(BaseModel):
    """can/frames: one CAN frame as seen on the bus, and its decoded signals.

    ``t_bus_ns``: the bus timestamp (the interface's, ns) or the receive time where the interface
    gives none; ``message``/``signals``: the decoder's result ("" / [] without a decoder or for
    an id it does not know); ``decode_error``: why decoding failed ("" if it did not).
    ``frame_index``/``cmd_seq``: a TorqueCmd frame the bridge sent, its index among those frames
    (from 0: the robot's ``CommandApplied.cmd_seq``) and the seq of the TorqueCommand it carried
    (``cmd_seq`` absent for the bridge's own zero-torque frames; both absent for other frames and in
    recordings of format /1): the evaluation joins the robot's applications to the controller's
    commands by them (``RunData.frame_commands``).
    """

    model_config = _STRICT
    t_bus_ns: int = Field(ge=0)
    arbitration_id: int = Field(ge=0, le=0x1FFFFFFF)
    is_extended_id: bool
    is_fd: bool = False
    is_remote_frame: bool = False
    dlc: int = Field(ge=0, le=64)
    data: list[int] = Field(max_length=64, description="payload bytes, 0..255 each")
    direction: Literal["rx", "tx"]
    channel: str = Field("", description="the bus the frame was seen on (vcan0, can0, …)")
    message: str = ""
    signals: list[CanSignal] = Field(default_factory=list)
    decode_error: str = ""
    frame_index: int | None = Field(None, ge=0, description="a TorqueCmd frame sent by the bridge: its index (from 0)")
    cmd_seq: int | None = Field(None, ge=0, description="the seq of the TorqueCommand that frame carried")


@dataclass(frozen=True)
class DecodedFrame:
    """What a CAN decoder returns for a frame it knows: the message name and numeric signals."""

    message: str
    signals: Mapping[str, float]


@dataclass(frozen=True)
class RunMetadata:
    """The run facts a recording carries as metadata records (taken as arguments, never read).

    scenario: the resolved scenario; theory: the theory results (None: not computed); packages:
    distribution -> version; host: hostname, cpus, platform, …; git_commit: the source revision
    (None if unknown).
    """

    run_id: str
    scenario: Mapping[str, object]
    theory: Mapping[str, object] | None
    packages: Mapping[str, str]
    host: Mapping[str, object]
    git_commit: str | None
    extra: Mapping[str, str] = field(default_factory=dict)

    def records(self) -> list[tuple[str, dict[str, str]]]:
        """The MCAP metadata records (name, str -> str map); JSON where a value is structured."""
        run = {"run_id": self.run_id, "git_commit": self.git_commit or ""}
        run.update({str(k): str(v) for k, v in self.extra.items()})
        return [
            (METADATA_RUN, run),
            (METADATA_SCENARIO, {"json": _json(self.scenario)}),
            (METADATA_THEORY, {"json": _json(self.theory)}),
            (METADATA_PACKAGES, {str(k): str(v) for k, v in self.packages.items()}),
            (METADATA_HOST, {"json": _json(self.host)}),
        ]

    @classmethod
    def from_records(cls, records: Mapping[str, Mapping[str, str]]) -> RunMetadata | None:
        """The RunMetadata back from metadata records (None when the run record is absent)."""
        run = records.get(METADATA_RUN)
        if run is None:
            return None
        extra = {k: v for k, v in run.items() if k not in ("run_id", "git_commit")}
        return cls(
            run_id=run.get("run_id", ""),
            scenario=json.loads(records.get(METADATA_SCENARIO, {}).get("json", "{}")),
            theory=json.loads(records.get(METADATA_THEORY, {}).get("json", "null")),
            packages=dict(records.get(METADATA_PACKAGES, {})),
            host=json.loads(records.get(METADATA_HOST, {}).get("json", "{}")),
            git_commit=run.get("git_commit") or None,
            extra=extra,
        )


def _json(value: object) -> str:
    """Stable JSON text of a metadata value (keys sorted; NaN/inf rejected)."""
    return json.dumps(value, sort_keys=True, allow_nan=False, default=str)
