"""open_recording: a MessageSource over run.mcap; clear errors for foreign, truncated and corrupt files."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest
from mcap.writer import Writer

from controller.errors import RecordingError
from harness.evaluate.source import MessageSource
from harness.record import RecordingWriter, RunMetadata, open_recording
from tests.unit.harness.record.samples import chunk_spans, sensors, steady_run

RIG = "rig0"


def _write(path: Path, n: int = 20, **kw) -> list:  # type: ignore[no-untyped-def]
    run = steady_run(n)
    with RecordingWriter(path, rig=RIG, **kw) as rec:
        rec.add_run_metadata(RunMetadata(run_id="r1", scenario={"rig": RIG}, theory=None, packages={"mcap": "1.6"},
                                         host={"hostname": "h"}, git_commit=None))
        rec.add_attachment("scenario.toml", b"rig='rig0'", "application/toml", 1)
        for s in run:
            rec.add_payload(s.stream, s.payload, s.t_recv_ns)
        rec.add_payload("sensors/wheels", b"{broken", run[-1].t_recv_ns + 1)
        rec.add_can_frame(arbitration_id=0x10, data=b"\x01", is_extended_id=False, direction="rx",
                          t_recv_ns=run[-1].t_recv_ns + 2)
    return run


def test_a_recording_is_a_message_source_in_log_time_order(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    run = _write(path)
    rec = open_recording(path)
    source: MessageSource = rec
    assert source.rig == RIG
    got = list(source.messages())
    assert [(r.stream, r.msg, r.t_recv_ns) for r in got] == [(s.stream, s.msg, s.t_recv_ns) for s in run]
    assert list(source.messages()) == got  # iterable more than once
    assert source.undecodable == {"sensors/wheels": 1}
    assert rec.per_stream["sensors/wheels"] == 20 and rec.per_stream["can/frames"] == 1
    assert rec.time_range_ns == (run[0].t_recv_ns, run[-1].t_recv_ns + 2)
    assert [u.payload for u in rec.undecodable_payloads()] == [b"{broken"]
    assert [f.frame.arbitration_id for f in rec.can_frames()] == [0x10]
    assert rec.run_metadata is not None and rec.run_metadata.run_id == "r1"
    assert [(a.name, a.data) for a in rec.attachments()] == [("scenario.toml", b"rig='rig0'")]


def test_log_time_order_even_when_receive_times_interleave_across_chunks(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, rig=RIG, chunk_size_bytes=512) as rec:
        for k in range(60):  # log times not monotonic in file order (two receivers' clocks, say)
            rec.add_message("sensors/wheels", sensors(k), 1_000 + (k % 2) * 10_000 + k)
    times = [r.t_recv_ns for r in open_recording(path).messages()]
    assert times == sorted(times) and len(times) == 60


@pytest.mark.parametrize(("content", "message"), [
    (b"", "not an MCAP file (empty file)"),
    (b"seq,t\n1,2\n", "not an MCAP file"),
    (b"\x89PNG\r\n\x1a\n" + bytes(100), "not the MCAP magic"),
])
def test_foreign_files(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=r"x\.mcap") as info:
        open_recording(path)
    assert message in str(info.value)


def test_an_mcap_that_is_not_ours(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("geometry_msgs/Pose", "ros2msg", b"float64 x")
        cid = w.register_channel("/odom", "cdr", sid)
        w.add_message(cid, log_time=1, data=b"\x00" * 8, publish_time=1)
        w.finish()
    with pytest.raises(RecordingError, match="not a tarc-hil recording"):
        open_recording(path)


def test_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot read the recording"):
        open_recording(tmp_path / "nope.mcap")


def test_a_truncated_file_points_at_recover(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path)
    data = path.read_bytes()
    for cut in (len(data) - 1, len(data) // 2, 20):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        with pytest.raises(RecordingError, match=r"truncated MCAP recording .*tarc-hil recover .*cut"):
            open_recording(cut_path)


def test_a_corrupt_chunk_is_named_with_recover(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path, n=60, chunk_size_bytes=2048)
    data = bytearray(path.read_bytes())
    chunks = chunk_spans(bytes(data))
    assert len(chunks) >= 3
    off, length = chunks[1]
    data[off + length - 10] ^= 0xFF  # inside the compressed data of the second chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"corrupt MCAP recording: a chunk does not read back .*tarc-hil recover"):
        open_recording(bad)


def test_a_corrupt_footer(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path)
    data = bytearray(path.read_bytes())
    data[-8 - 29] = 0x42  # the footer's opcode
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt MCAP recording: the footer or summary does not parse"):
        open_recording(path)


def test_a_damaged_summary_section_is_corrupt_not_read_wrongly(tmp_path: Path) -> None:
    """mcap's reader does not check the summary CRC: a flipped byte in a chunk index or a channel record
    of the summary was read as it was (chunks skipped or misplaced, a report with other figures), and
    a footer pointing outside the file raised OSError (a traceback)."""
    path = tmp_path / "run.mcap"
    _write(path, n=60, chunk_size_bytes=2048)
    data = path.read_bytes()
    footer_at = len(data) - 8 - 29
    summary_start = struct.unpack_from("<Q", data, footer_at + 9)[0]
    assert 8 < summary_start < footer_at
    for pos in range(summary_start, footer_at, 5):
        bad = bytearray(data)
        bad[pos] ^= 0x10
        path.write_bytes(bytes(bad))
        with pytest.raises(RecordingError, match="corrupt MCAP recording"):
            open_recording(path)
    bad = bytearray(data)
    struct.pack_into("<Q", bad, footer_at + 9, 2 ** 62)
    path.write_bytes(bytes(bad))
    with pytest.raises(RecordingError, match=f"summary section at byte {2 ** 62}, outside the file"):
        open_recording(path)


@pytest.mark.parametrize("fmt, ok", [("tarc-hil-recording/1", True), ("tarc-hil-recording/2", True),
                                     ("tarc-hil-recording/3", False), ("tarc-hil-recording/x", False),
                                     ("other-recording/2", False)])
def test_formats_this_reader_knows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str, ok: bool) -> None:
    """/1 (before CAN frame records had frame_index/cmd_seq) and /2 read; a newer version or another
    family is refused with a message naming it, not read wrongly."""
    from harness.record import writer

    monkeypatch.setattr(writer, "FORMAT", fmt)
    path = tmp_path / "run.mcap"
    _write(path, 3)
    if ok:
        assert open_recording(path).rig == RIG
    else:
        with pytest.raises(RecordingError, match=f"recording format '{fmt}' is not one this reader knows"):
            open_recording(path)


@pytest.mark.parametrize("cut", [1, 5, 7])
def test_a_file_cut_inside_the_magic_is_truncated_not_foreign(tmp_path: Path, cut: int) -> None:
    """It said "starts with b'\\x89MCAP', not the MCAP magic"; recover said "no MCAP magic at the start"."""
    from harness.record import recover

    path = tmp_path / "run.mcap"
    _write(path)
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(path.read_bytes()[:cut])
    with pytest.raises(RecordingError, match=f"truncated MCAP recording \\({cut} bytes: it ends inside the MCAP magic"):
        open_recording(cut_path)
    with pytest.raises(RecordingError, match=f"truncated MCAP recording \\({cut} bytes: it ends inside the MCAP magic"):
        recover(cut_path, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_a_source_that_is_no_regular_file_is_named_so(tmp_path: Path) -> None:
    """`tarc-hil report /dev/zero` said "not an MCAP file (empty file)", `report <(cat run.mcap)` "File or
    stream is not seekable.", and `report FIFO` (no writer) hung in open."""
    path = tmp_path / "run.mcap"
    _write(path)
    r, w = os.pipe()
    try:
        os.write(w, path.read_bytes()[:1000])
        os.close(w)
        with pytest.raises(RecordingError, match="not a regular file .*save it to one first"):
            open_recording(f"/dev/fd/{r}")
    finally:
        os.close(r)
    if Path("/dev/zero").exists():
        with pytest.raises(RecordingError, match="/dev/zero: not a regular file"):
            open_recording("/dev/zero")


def test_a_directory_is_named_as_one_with_the_run_recording_it_holds(tmp_path: Path) -> None:
    """`tarc-hil report DIR` said "cannot read the recording: Is a directory"."""
    from harness.record import recover

    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecordingError) as info:
        open_recording(empty)
    assert str(info.value) == f"{empty}: is a directory, not a recording"
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    _write(run_dir / "run.mcap")
    for attempt in (lambda: open_recording(run_dir), lambda: recover(run_dir, tmp_path / "out.mcap")):
        with pytest.raises(RecordingError) as info:
            attempt()
        assert str(info.value) == f"{run_dir}: is a directory, not a recording (its recording: {run_dir / 'run.mcap'})"
