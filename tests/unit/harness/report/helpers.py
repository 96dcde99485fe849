"""A complete recording of a short lockstep run (run_info … run_end), written with RecordingWriter."""

from __future__ import annotations

from pathlib import Path

from harness.nodes.recorder import can_frame_fields
from harness.record import CAN_FRAMES, RecordingWriter
from harness.record.foxglove import desired_path
from harness.run.lockstep import LockstepResult, run_lockstep
from harness.scenario import Scenario
from harness.wire import encode
from harness.wire.plan import RunPlan


def lockstep_recording(path: Path, scenario: Scenario | None = None,
                       plan: RunPlan | None = None, chunk_size_bytes: int | None = None) -> tuple[LockstepResult, Path]:
    """Run ``scenario`` in lockstep (on ``plan``) and record every message it carried into ``path``,
    the bridge's ``can/frames`` as CAN frame records, as the recorder node does."""
    sc = scenario if scenario is not None else Scenario(rig="rep0", duration_s=1.0)
    res = run_lockstep(sc, plan=plan)
    t_first = min(r.t_recv_ns for r in res.source.items)
    sizes = {} if chunk_size_bytes is None else {"chunk_size_bytes": chunk_size_bytes}
    with RecordingWriter(path, rig=sc.rig, clock=lambda: 0, **sizes) as w:
        dp = desired_path(sc.resolved())
        if dp is not None:
            w.add_desired_path(dp, t_first)
        for r in sorted(res.source.items, key=lambda r: r.t_recv_ns):
            if r.stream == CAN_FRAMES:
                w.add_can_frame(t_recv_ns=r.t_recv_ns, **can_frame_fields(encode(r.msg)))
            else:
                w.add_message(r.stream, r.msg, r.t_recv_ns)
    return res, path
