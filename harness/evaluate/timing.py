"""Timing of a run, from recorded time stamps only (never from the configuration).

- ``loop_latency_s``: per applied command, ``CommandApplied.t_sample_ns − meas_t_sample_ns``:
  from the sensor sample to the moment the plant applied the answering torque; split at the
  controller's sample instant into ``measurement_age_s`` (TorqueCommand.t_sample_ns −
  meas_t_sample_ns: how old the freshest measurement was when the controller sampled) and
  ``command_path_s`` (CommandApplied.t_sample_ns − the command's t_sample_ns: compute — none when
  the law ran ahead of the instant, timer mode's ``precomputed`` — transport hop(s) and the plant's
  wake-up).
- ``effective_delay_s``: per PlantTruth sample with a held command, ``t_sample_ns −
  held_meas_t_sample_ns``: the age of the data behind the torque acting at that instant (loop
  latency plus the zero-order hold).
- ``sampling_interval_s``: differences of consecutive controller sample times
  (ControllerTelemetry.t_sample_ns; TorqueCommand.t_sample_ns when no telemetry was collected).

- ``loop_stages_s``: the loop of each applied command cut at the stage times the nodes stamp
  (``LOOP_STAGES``: WheelSensors, ControllerTelemetry's ``*_ns`` stage fields, CommandApplied's),
  so every part of the measurement age and of the command path has a name; a stage is measured
  where both of its time stamps were recorded (none over CAN, whose frames carry no stage times).
  A timer-mode sample whose law ran before its instant (the controller's ``precomputed``) has the
  law's stages before the wait (``LOOP_STAGES_PRECOMPUTED``); a run mixing both kinds (some
  measurements arriving too late to run ahead) mixes them under the same stage names, in the
  proportion the controller's ``precomputed`` counter gives.

Each as ``{p50, p99, max, n}`` over the run window [t_start_ns, t_stop_ns].
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from harness.evaluate.data import RunData, in_window
from harness.evaluate.stats import Percentiles, percentiles
from harness.wire.messages import CommandApplied, ControllerTelemetry, NodeStats, PlantTruth, TorqueCommand, WheelSensors
from harness.wire.enums import Counter, Role


def timing_metrics(data: RunData, t_start_ns: int | None, t_stop_ns: int | None) -> dict[str, Percentiles | None]:
    """The five timing figures of the module docstring."""
    applied = [m for m in data.of_type(CommandApplied) if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)]
    loop = [(m.t_sample_ns - m.meas_t_sample_ns) / 1e9 for m in applied]
    truth = [m for m in data.of_type(PlantTruth) if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)]
    eff = [(m.t_sample_ns - m.held_meas_t_sample_ns) / 1e9 for m in truth
           if m.held_cmd_seq >= 0 and m.held_meas_t_sample_ns >= 0]
    ts = sorted({m.t_sample_ns for m in data.of_type(ControllerTelemetry)
                 if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)})
    if len(ts) < 2:
        ts = sorted({m.t_sample_ns for m in data.of_type(TorqueCommand) if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)})
    intervals = list(np.diff(np.asarray(ts, dtype=np.int64)) / 1e9) if len(ts) >= 2 else []
    cmds = {m.seq: m for m in data.of_type(TorqueCommand)}
    age = [(c.t_sample_ns - c.meas_t_sample_ns) / 1e9 for c in cmds.values()
           if in_window(c.t_sample_ns, t_start_ns, t_stop_ns)]
    path = [(m.t_sample_ns - cmds[m.cmd_seq].t_sample_ns) / 1e9 for m in applied if m.cmd_seq in cmds]
    return {
        "sampling_interval_s": percentiles(intervals),
        "loop_latency_s": percentiles(loop),
        "effective_delay_s": percentiles(eff),
        "measurement_age_s": percentiles(age),
        "command_path_s": percentiles(path),
    }


LOOP_STAGES: tuple[tuple[str, str, str], ...] = (
    ("sensor_publish", "sensor t_sample_ns", "sensor t_pub_ns"),  # the plant: sensing instant → sensors built
    ("sensor_transport", "sensor t_pub_ns", "meas_t_recv_ns"),  # encode, put, Zenoh → controller's callback
    ("controller_wakeup", "meas_t_recv_ns", "meas_t_wake_ns"),  # callback → the executor hands it over
    ("sensor_decode", "meas_t_wake_ns", "meas_t_decoded_ns"),  # decode and checks
    ("sample_wait", "meas_t_decoded_ns", "cmd t_sample_ns"),  # timer mode: until the sampling instant
    ("law_prepare", "sample start", "law_t_start_ns"),  # staleness checks, the reference (timer mode: ready)
    ("law", "law_t_start_ns", "law end"),  # the law's step (compute_time_ns)
    ("command_build", "law end", "cmd_t_pub_ns"),  # telemetry snapshot, TorqueCommand built
    ("command_encode", "cmd_t_pub_ns", "cmd_t_encoded_ns"),
    ("command_put", "cmd_t_encoded_ns", "cmd_t_put_ns"),  # the transport's put
    ("command_transport", "cmd_t_put_ns", "cmd_t_recv_ns"),  # Zenoh → the plant's callback
    ("plant_wakeup", "cmd_t_recv_ns", "applied t_sample_ns"),  # callback → the executor hands it over
    ("plant_integrate", "applied t_sample_ns", "t_integrated_ns"),  # physics up to the wake-up
    ("plant_apply", "t_integrated_ns", "applied t_pub_ns"),  # decode, checks, apply
)
"""(stage, from, to): the loop's stages in order. ``sample start`` is the later of the command's
t_sample_ns and the measurement's decode (on_sensor: the sample starts at the measurement's wake-up,
before its decode); ``law end`` = law_t_start_ns + compute_time_ns."""

LOOP_STAGES_PRECOMPUTED: tuple[tuple[str, str, str], ...] = (
    *LOOP_STAGES[:4],
    ("law_prepare", "meas_t_decoded_ns", "law_t_start_ns"),  # the reference at the measurement's time
    ("law", "law_t_start_ns", "law end"),
    ("sample_wait", "law end", "cmd t_sample_ns"),  # the telemetry snapshot, then until the sampling instant
    ("command_build", "cmd t_sample_ns", "cmd_t_pub_ns"),  # the TorqueCommand's arguments
    *LOOP_STAGES[8:],
)
"""The same stages of a timer-mode sample whose law ran as its measurement arrived (law_t_start_ns
before the command's t_sample_ns: ``precomputed``), in their order."""


def loop_stages(data: RunData, t_start_ns: int | None, t_stop_ns: int | None) -> dict[str, Percentiles]:
    """Per stage of ``LOOP_STAGES``, its duration over the applied commands of the run window (s)."""
    sensors = {m.seq: m for m in data.of_type(WheelSensors)}
    tel = {m.cmd_seq: m for m in data.of_type(ControllerTelemetry) if m.cmd_seq is not None}
    cmds = {m.seq: m for m in data.of_type(TorqueCommand)}
    out: dict[str, list[float]] = {name: [] for name, _, _ in LOOP_STAGES}
    for a in data.of_type(CommandApplied):
        if not in_window(a.t_sample_ns, t_start_ns, t_stop_ns):
            continue
        t = tel.get(a.cmd_seq)
        c = cmds.get(a.cmd_seq)
        s = sensors.get(a.meas_seq)
        stamps: dict[str, int | None] = {
            "applied t_sample_ns": a.t_sample_ns, "applied t_pub_ns": a.t_pub_ns,
            "cmd_t_recv_ns": a.cmd_t_recv_ns, "t_integrated_ns": a.t_integrated_ns,
            "sensor t_sample_ns": s.t_sample_ns if s is not None else None,
            "sensor t_pub_ns": s.t_pub_ns if s is not None else None,
            "cmd t_sample_ns": c.t_sample_ns if c is not None else None,
        }
        if t is not None and t.meas_seq == a.meas_seq:
            for name in ("meas_t_recv_ns", "meas_t_wake_ns", "meas_t_decoded_ns", "law_t_start_ns", "cmd_t_pub_ns",
                         "cmd_t_encoded_ns", "cmd_t_put_ns"):
                stamps[name] = getattr(t, name)
            if t.law_t_start_ns is not None:
                stamps["law end"] = t.law_t_start_ns + t.compute_time_ns
        cs, dec = stamps["cmd t_sample_ns"], stamps.get("meas_t_decoded_ns")
        stamps["sample start"] = cs if dec is None or cs is None else max(cs, dec)
        if dec is not None and cs is not None and cs < dec:
            stamps["cmd t_sample_ns"] = dec  # on_sensor: no wait
        law_t = stamps.get("law_t_start_ns")
        table = LOOP_STAGES_PRECOMPUTED if law_t is not None and cs is not None and law_t < cs else LOOP_STAGES
        for name, a_key, b_key in table:
            t0, t1 = stamps.get(a_key), stamps.get(b_key)
            if t0 is not None and t1 is not None:
                out[name].append((t1 - t0) / 1e9)
    return {name: p for name, v in out.items() if (p := percentiles(v)) is not None}


def deadline_misses(data: RunData) -> int | None:
    """The controller's cumulative deadline-miss counter: the max of its telemetry's and of its last
    NodeStats ``counters["deadline_misses"]`` (None: neither seen)."""
    vals = [m.deadline_misses for m in data.of_type(ControllerTelemetry)]
    st = data.last_stats().get(Role.CONTROLLER)
    if st is not None and Counter.DEADLINE_MISSES in st.counters:
        vals.append(int(st.counters[Counter.DEADLINE_MISSES]))
    return max(vals, default=None)


def final_c_hat(data: RunData) -> float | None:
    """ĉ of the controller's last telemetry sample (TARC, ASMC), None for laws without one."""
    last = None
    for m in data.of_type(ControllerTelemetry):
        if last is None or m.seq > last.seq:
            last = m
    return None if last is None else last.c_hat


def node_counters(data: RunData) -> dict[str, dict[str, int]]:
    """Each node's last NodeStats counters (cumulative since the node started)."""
    return {n: dict(st.counters) for n, st in data.last_stats().items() if isinstance(st, NodeStats)}


def can_frame_command(frames: dict[int, int | None], by_seq: dict[int, TorqueCommand],
                      applied: CommandApplied) -> TorqueCommand | Literal["zero_torque"] | None:
    """Over CAN, the TorqueCommand the robot applied in ``applied`` (whose cmd_seq is the TorqueCmd
    frame's index): the one the bridge sent in that frame (``RunData.frame_commands``) when it
    answers the same measurement; ``"zero_torque"`` for the bridge's own zero-torque frames;
    None when the map cannot tell (a frame it does not hold; a command answering another
    measurement: the robot's frame index, unwrapped from a 4-bit counter, is off after 16 frames
    lost in a row or a reordered pair)."""
    if applied.cmd_seq not in frames:
        return None
    seq = frames[applied.cmd_seq]
    if seq is None:
        return "zero_torque"
    cmd = by_seq.get(seq)
    return cmd if cmd is not None and cmd.meas_seq == applied.meas_seq else None


def commands_fate(data: RunData, t_start_ns: int | None, t_stop_ns: int | None,
                  over_can: bool) -> tuple[int, int] | None:
    """(sampled, not applied): the controller's TorqueCommands sampled in the run window (those the
    collector or the recording holds) and how many of them no CommandApplied answers at any time —
    a command sampled just before the window closes is applied just after it, and still counts as
    applied. Matched by ``cmd_seq`` on a direct run; over CAN the robot's cmd_seq is the TorqueCmd
    frame's index, mapped to the command the bridge sent in it (``can_frame_command``); an
    application whose frame gives no command answering its measurement (a frame not in the map, an
    index off after 16 lost frames) counts every command answering the same measurement
    (``meas_seq``) as applied; one of the bridge's zero-torque frames applies none. None when
    nothing was sampled in the window or the run never started."""
    if t_start_ns is None:
        return None
    cmds = {c.seq: c for c in data.of_type(TorqueCommand) if in_window(c.t_sample_ns, t_start_ns, t_stop_ns)}
    if not cmds:
        return None
    applied = data.of_type(CommandApplied)
    if over_can:
        by_seq = {c.seq: c for c in data.of_type(TorqueCommand)}
        done: set[int] = set()
        answered: set[int] = set()  # measurements answered by frames the map cannot tell
        for a in applied:
            joined = can_frame_command(data.frame_commands, by_seq, a)
            if joined is None:
                answered.add(a.meas_seq)
            elif isinstance(joined, TorqueCommand):  # (a zero-torque frame applied no command)
                done.add(joined.seq)
        missing = sum(1 for c in cmds.values() if c.seq not in done and c.meas_seq not in answered)
    else:
        done = {a.cmd_seq for a in applied}
        missing = sum(1 for seq in cmds if seq not in done)
    return len(cmds), missing
