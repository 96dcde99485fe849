"""recover: every intact record of a truncated or corrupt recording, rewritten as a valid MCAP."""

from __future__ import annotations

import io
import os
import stat
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from controller.errors import RecordingError
from harness.record import RecordingWriter, RunMetadata, open_recording, recover
from tests.unit.harness.record.samples import chunk_spans, steady_run

RIG = "rig0"


def _write(path: Path, n: int = 80) -> None:
    with RecordingWriter(path, rig=RIG, chunk_size_bytes=3000) as rec:
        rec.add_run_metadata(RunMetadata(run_id="r1", scenario={"rig": RIG}, theory=None, packages={},
                                         host={}, git_commit="c0ffee"))
        rec.add_attachment("scenario.toml", b"rig='rig0'", "application/toml", 1)
        for s in steady_run(n):
            rec.add_payload(s.stream, s.payload, s.t_recv_ns)


def _messages(path: Path) -> list[tuple[str, bytes, int, int, int]]:
    with open(path, "rb") as f:
        return [(c.topic, m.data, m.log_time, m.publish_time, m.sequence)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _chunk_messages(data: bytes) -> list[tuple[int, int, int]]:
    """(chunk end offset, messages in it, index of its first message in file order)."""
    out, seen = [], 0
    for off, length in chunk_spans(data):
        chunk = next(StreamReader(io.BytesIO(data[off:off + length]), skip_magic=True, emit_chunks=True).records)
        assert isinstance(chunk, Chunk)
        n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
        out.append((off + length, n, seen))
        seen += n
    return out


def test_a_complete_file_is_copied_whole(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src)
    report = recover(src, tmp_path / "out.mcap")
    assert report.complete and report.lost == [] and report.orphan_messages == 0
    assert _messages(tmp_path / "out.mcap") == _messages(src)
    assert report.total_messages == len(_messages(src))
    assert {"tarc_hil.recording", "tarc_hil.run"} <= set(report.metadata) and report.attachments == ["scenario.toml"]
    rec = open_recording(tmp_path / "out.mcap")
    assert rec.run_metadata is not None and rec.run_metadata.git_commit == "c0ffee"
    assert rec.metadata["tarc_hil.recovered"]["complete"] == "true"
    assert "recovered" in report.text() and "the source was complete" in report.text()


def test_truncation_anywhere_keeps_every_complete_chunk_before_the_cut(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src)
    data = src.read_bytes()
    original = _messages(src)
    chunks = _chunk_messages(data)
    assert len(chunks) >= 4
    first_chunk = chunk_spans(data)[0][0]
    data_end = data.rindex(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00") + 13  # DataEnd: opcode, length 4, crc
    cuts = sorted({first_chunk, first_chunk + 5, *(end for end, _, _ in chunks), *(end - 1 for end, _, _ in chunks),
                   *range(first_chunk, len(data), max(1, len(data) // 40)), len(data) - 8})
    for cut in cuts:
        cut_file = tmp_path / f"cut{cut}.mcap"
        cut_file.write_bytes(data[:cut])
        out = tmp_path / f"rec{cut}.mcap"
        report = recover(cut_file, out)
        expected = sum(n for end, n, _ in chunks if end <= cut)
        got = _messages(out)
        assert got == original[:expected], cut
        assert report.total_messages == expected
        assert report.complete == (cut >= data_end), cut  # complete: the DataEnd record survived
        assert report.holes == []  # a cut-off end is not a gap inside the recording
        assert report.last_log_time_ns == (original[expected - 1][2] if expected else None)
        assert open_recording(out).rig == RIG  # the salvaged file is a valid recording
        inside = [off for off, length in chunk_spans(data) if off < cut < off + length]
        if inside:  # a half-written chunk: reported lost from its first byte to the end of the file
            assert (report.lost[-1].offset, report.lost[-1].offset + report.lost[-1].length) == (inside[0], cut)
            assert "cut off by the end of the file" in report.lost[-1].what


def test_a_damaged_chunk_is_skipped_and_the_rest_salvaged(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src)
    data = bytearray(src.read_bytes())
    chunks = _chunk_messages(bytes(data))
    spans = chunk_spans(bytes(data))
    middle = len(spans) // 2  # every channel is defined by then (in the first chunks)
    off, length = spans[middle]
    data[off + length - 20] ^= 0x55
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = recover(bad, tmp_path / "out.mcap")
    original = _messages(src)
    _, n, first = chunks[middle]
    assert _messages(tmp_path / "out.mcap") == original[:first] + original[first + n:]
    assert [p.offset for p in report.lost] == [off] and "damaged chunk" in report.lost[0].what
    assert report.complete  # the walk went on to the end after the damaged chunk
    assert report.holes == report.lost and report.bytes_lost == length  # the whole chunk record, header included
    text = report.text()  # read to the end, but not complete: the account says what was lost
    assert "nothing lost" not in text and "parts of it lost" in text
    assert f"lost {report.bytes_lost} bytes in 1 part(s)" in text
    meta = open_recording(tmp_path / "out.mcap").metadata["tarc_hil.recovered"]
    assert meta["holes"] == "1" and meta["lost_parts"] == "1" and meta["complete"] == "true"


def test_messages_whose_channel_was_lost_are_counted_as_orphans(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src)
    data = bytearray(src.read_bytes())
    chunks = _chunk_messages(bytes(data))
    off, length = chunk_spans(bytes(data))[0]  # the first chunk defines the first streams' channels
    data[off + length - 20] ^= 0x55
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = recover(bad, tmp_path / "out.mcap")
    assert report.orphan_messages > 0 and "channel was defined in a lost part" in report.text()
    assert report.total_messages + report.orphan_messages + chunks[0][1] == len(_messages(src))


def test_garbage_after_the_header_stops_the_walk(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src)
    data = src.read_bytes()
    first = chunk_spans(data)[0][0]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:first] + b"\xee" + data[first + 1:])
    report = recover(bad, tmp_path / "out.mcap")
    assert report.total_messages == 0 and "unknown record" in report.lost[-1].what
    assert report.metadata[:2] == ["tarc_hil.recording", "tarc_hil.run"]  # what came before is kept


def test_refusals(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src, n=3)
    with pytest.raises(RecordingError, match="never writes over its source"):
        recover(src, src)
    (tmp_path / "exists.mcap").write_bytes(b"x")
    with pytest.raises(RecordingError, match="already exists"):
        recover(src, tmp_path / "exists.mcap")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        recover(text, tmp_path / "o.mcap")
    with pytest.raises(RecordingError, match="cannot read"):
        recover(tmp_path / "missing.mcap", tmp_path / "o2.mcap")


def test_a_source_that_is_no_regular_file_is_refused(tmp_path: Path) -> None:
    """`tarc-hil recover <(cat cut.mcap)` (a pipe: size 0) "recovered 0 messages", "read 0 of 0 bytes;
    lost -8 bytes", wrote an empty recording and exited 0; a FIFO without a writer hung."""
    src = tmp_path / "run.mcap"
    _write(src, n=3)
    r, w = os.pipe()
    try:
        os.write(w, src.read_bytes()[:1000])
        os.close(w)
        with pytest.raises(RecordingError, match="not a regular file .*save it to one first"):
            recover(f"/dev/fd/{r}", tmp_path / "out.mcap")
    finally:
        os.close(r)
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    with pytest.raises(RecordingError, match="not a regular file"):
        recover(fifo, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_an_output_directory_or_a_hard_link_to_the_source_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "run.mcap"
    _write(src, n=3)
    (tmp_path / "outdir").mkdir()
    with pytest.raises(RecordingError, match="is a directory: recover writes one file") as err:
        recover(src, tmp_path / "outdir", overwrite=True)
    assert "--force" not in str(err.value)
    before = src.read_bytes()
    (tmp_path / "link.mcap").hardlink_to(src)
    with pytest.raises(RecordingError, match="never writes over its source"):
        recover(src, tmp_path / "link.mcap", overwrite=True)
    assert src.read_bytes() == before


def test_a_failed_recovery_leaves_no_partial_file_and_keeps_the_earlier_output(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    mod = importlib.import_module("harness.record.recover")  # the module (harness.record exports the function)

    src = tmp_path / "run.mcap"
    _write(src, n=3)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"the earlier output")

    def full_disk(*_a: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mod, "_walk", full_disk)
    with pytest.raises(RecordingError, match="No space left on device"):
        recover(src, out, overwrite=True)
    assert out.read_bytes() == b"the earlier output"
    with pytest.raises(RecordingError):
        recover(src, tmp_path / "new.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap", "run.mcap"]


def test_force_writes_through_a_symbolic_link_and_keeps_the_replaced_files_mode(tmp_path: Path) -> None:
    """The link stays a link (its file replaced, as writing through it did), the file keeps its permissions."""
    src = tmp_path / "run.mcap"
    _write(src, n=3)
    (tmp_path / "elsewhere").mkdir()
    real = tmp_path / "elsewhere" / "kept.mcap"
    real.write_bytes(b"the earlier output")
    real.chmod(0o640)
    link = tmp_path / "link.mcap"
    link.symlink_to(real)
    recover(src, link, overwrite=True)
    assert link.is_symlink() and link.resolve() == real.resolve()
    assert _messages(real) == _messages(src) and stat.S_IMODE(real.stat().st_mode) == 0o640
    assert sorted(p.name for p in real.parent.iterdir()) == ["kept.mcap"]  # no temporary file left
    dangling = tmp_path / "dangling.mcap"
    dangling.symlink_to(tmp_path / "nowhere.mcap")
    with pytest.raises(RecordingError, match="already exists"):
        recover(src, dangling)



def test_force_onto_a_special_file_writes_into_it_and_never_renames_over_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`--out /dev/null --force` (a dry run) renamed a regular file over the device node (as root: /dev/null
    gone). os.replace is stubbed, so a regression fails here without touching /dev/null."""
    null = Path(os.devnull)
    if not stat.S_ISCHR(os.stat(null).st_mode):
        pytest.skip(f"{null} is no character device here")
    src = tmp_path / "run.mcap"
    _write(src, n=3)
    renamed: list[tuple[object, object]] = []
    monkeypatch.setattr(os, "replace", lambda a, b: renamed.append((a, b)))
    report = recover(src, null, overwrite=True)
    assert renamed == [] and report.complete and report.total_messages == len(_messages(src))
    assert stat.S_ISCHR(os.stat(null).st_mode)
