"""The session file: indexed, compressed, every CRC and digest checked on read, and recovery
that drops damage instead of re-signing it."""

from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from acquisition.cli import main
from acquisition.inspect import check_integrity
from acquisition.recorder import SessionRecorder
from drivers.base import ArmState, CapturedFile
from drivers.clock import ManualClock
from rlff import session as S
from rlff.geometry import Pose
from rlff.lytro.container_write import write_lfr

CALIBRATION = bytes(range(256)) * 40


def _lfr(seed: int, n_bytes: int = 4000) -> bytes:
    raw = np.random.default_rng(seed).integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
    return write_lfr(raw, {"image": {"width": 40, "height": 80}})


def write_session(path, n=3, samples_per_move=20, lfr_bytes=4000):
    """A small session like run_session writes: metadata, calibration, pose stream, captures."""
    clock = ManualClock()
    datas = []
    with SessionRecorder(path, clock) as rec:
        rec.add_metadata(S.SESSION_METADATA, {"session_name": "t", "n_poses": str(n)})
        rec.attach(S.CALIBRATION_ATTACHMENT, S.CALIBRATION_MEDIA_TYPE, CALIBRATION)
        rec.checkpoint()
        for k in range(n):
            for j in range(samples_per_move):
                clock.advance(0.01)
                pose = Pose.from_rotvec(0.4 + 0.01 * k + 0.0005 * j, 0.0, 0.6, np.pi, 0, 0)
                state = ArmState(pose, 100.0 + k, clock.monotonic_ns(), clock.wall_ns(), True)
                rec.record_arm_state(state, Pose.identity())
            data = _lfr(k, lfr_bytes)
            datas.append(data)
            cap = CapturedFile(f"IMG_{k:04d}.LFR", data, clock.monotonic_ns(), clock.wall_ns())
            rec.record_capture(k, 1, cap, state, pose, Pose.identity(), {}, 0, "camera")
        rec.record_event("complete", "all poses captured")
    return datas


@pytest.fixture
def session(tmp_path):
    path = tmp_path / "s.mcap"
    datas = write_session(path)
    return path, datas


def _flip(path, offset, out):
    blob = bytearray(path.read_bytes())
    blob[offset] ^= 0x40
    out.write_bytes(bytes(blob))
    return out


def _summary(path):
    with path.open("rb") as f:
        return make_reader(f).get_summary()


# ---- indexed and compressed ----------------------------------------------------------------
def test_summary_has_chunk_and_message_indexes_and_zstd_chunks(session):
    path, datas = session
    summary = _summary(path)
    assert len(summary.chunk_indexes) >= 3  # at least one chunk per capture (checkpoints)
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    names = {i.name: i for i in summary.attachment_indexes}
    assert set(names) == {S.CALIBRATION_ATTACHMENT} | {
        S.capture_attachment_name(k, 1) for k in range(3)}
    with path.open("rb") as f:  # the library's validating stream reader accepts every CRC
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Attachment" for r in records) == 4
    s = S.read_session(path)
    for k, data in enumerate(datas):  # raw and bit-exact
        assert s.attachment(S.capture_attachment_name(k, 1)) == data
    assert s.chunk_bytes_uncompressed > s.chunk_bytes_compressed > 0


class _CountingFile(io.FileIO):
    """Counts the bytes really read from disk (wrapped in a BufferedReader by the caller)."""

    read_bytes = 0

    def readinto(self, b):  # type: ignore[override]
        n = super().readinto(b)
        _CountingFile.read_bytes += n or 0
        return n

    def readall(self):  # type: ignore[override]
        data = super().readall()
        _CountingFile.read_bytes += len(data)
        return data


def test_one_captures_pose_is_read_through_the_index_without_scanning(tmp_path, monkeypatch):
    path = tmp_path / "long.mcap"
    write_session(path, n=12, lfr_bytes=200_000)
    size = path.stat().st_size
    real_open = type(path).open

    def counting_open(self, mode="r", *a, **k):
        if self == path and "b" in mode:
            return io.BufferedReader(_CountingFile(str(self), "r"))
        return real_open(self, mode, *a, **k)

    monkeypatch.setattr(type(path), "open", counting_open)
    _CountingFile.read_bytes = 0
    cap = S.read_capture(path, 7)
    assert cap is not None and cap.pose_index == 7
    assert cap.measured_pose is not None
    assert abs(cap.measured_pose.translation_m[0] - (0.4 + 0.07 + 0.0005 * 19)) < 1e-9
    # the summary plus one chunk: a small fraction of the file, no attachment read
    assert _CountingFile.read_bytes < min(size / 20, 200_000)
    assert S.read_capture(path, 99) is None


# ---- integrity: every CRC and digest, info exits 4 ----------------------------------------
def test_intact_session_verifies_and_info_exits_0(session, capsys):
    path, _ = session
    report = check_integrity(path)
    assert report.ok, report.problems
    assert report.file.data_crc_ok is True and report.file.summary_crc_ok is True
    assert report.file.attachments[S.CALIBRATION_ATTACHMENT].ok
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "all captures verified" in out
    assert "/arm/pose" in out and "zstd" in out  # per-topic table and compression


def test_info_lists_topic_counts_rates_and_sizes(session):
    path, _ = session
    s = S.read_session(path)
    pose = s.topics[S.TOPIC_POSE]
    assert pose.messages == 60 and pose.schema == "foxglove.PoseInFrame"
    assert pose.rate_hz > 0 and pose.bytes > 0
    assert s.topics[S.TOPIC_CAPTURE].messages == 3


def _offset_in_chunk(path):
    ci = _summary(path).chunk_indexes[1]
    return ci.chunk_start_offset + ci.chunk_length - 10  # inside the compressed records


def _offset_in_attachment(path, name):
    i = next(i for i in _summary(path).attachment_indexes if i.name == name)
    return i.offset + i.length - 100  # inside the payload


@pytest.mark.parametrize("where", ["chunk", "lfr", "calibration", "metadata", "header",
                                   "summary"])
def test_a_flipped_byte_anywhere_makes_info_exit_4(session, tmp_path, where, capsys):
    path, _ = session
    blob = path.read_bytes()
    offset = {
        "chunk": lambda: _offset_in_chunk(path),
        "lfr": lambda: _offset_in_attachment(path, S.capture_attachment_name(1, 1)),
        "calibration": lambda: _offset_in_attachment(path, S.CALIBRATION_ATTACHMENT),
        "metadata": lambda: blob.find(b"n_poses") + 7 + 4,  # the value "3"
        "header": lambda: 8 + 9 + 4 + 4 + 2,  # in the Header's library name: only the
        # data-section CRC covers it
        "summary": lambda: blob.rfind(b"/arm/pose"),  # the summary's copy of the channel
    }[where]()
    bad = _flip(path, offset, tmp_path / f"bad_{where}.mcap")
    assert main(["info", str(bad)]) == 4
    assert "PROBLEMS" in capsys.readouterr().out
    assert not check_integrity(bad).ok


def test_a_capture_event_whose_digest_fails_is_reported(tmp_path):
    path = tmp_path / "d.mcap"
    with S.SessionWriter(path) as w:
        w.add_metadata(S.SESSION_METADATA, {"session_name": "t", "n_poses": "1"})
        body = S.with_digest({"pose_index": 0, "attempt": 1, "status": "failed",
                              "measured_pose": Pose.identity().to_dict()})
        body["measured_pose"]["translation_m"][0] = 0.5  # changed after it was signed
        w.message(S.TOPIC_CAPTURE, body, 1)
    s = S.read_session(path)
    assert any("digest" in p for p in s.problems)
    assert main(["info", str(path)]) == 4


# ---- recover: drops damage, never re-signs -------------------------------------------------
def test_recover_drops_a_damaged_calibration_instead_of_resigning_it(session, tmp_path):
    path, datas = session
    bad = _flip(path, _offset_in_attachment(path, S.CALIBRATION_ATTACHMENT),
                tmp_path / "badcal.mcap")
    report = S.recover(bad)
    assert any(S.CALIBRATION_ATTACHMENT in d for d in report.dropped)
    s = S.read_session(report.output)
    assert S.CALIBRATION_ATTACHMENT not in s.attachment_names
    assert [s.attachment(c.attachment) for c in s.good_captures] == datas
    assert check_integrity(report.output).ok
    recovery = json.loads(s.metadata[S.RECOVERY_METADATA]["dropped"])
    assert any(S.CALIBRATION_ATTACHMENT in d for d in recovery)


def test_recover_drops_a_damaged_lfr_and_keeps_the_others(session, tmp_path):
    path, datas = session
    bad = _flip(path, _offset_in_attachment(path, S.capture_attachment_name(1, 1)),
                tmp_path / "badlfr.mcap")
    report = S.recover(bad)
    s = S.read_session(report.output)
    assert S.capture_attachment_name(1, 1) not in s.attachment_names
    for k in (0, 2):
        assert s.attachment(S.capture_attachment_name(k, 1)) == datas[k]
    assert check_integrity(report.output).problems == [
        f"capture {S.capture_attachment_name(1, 1)!r} is recorded but its attachment is "
        "missing"]


def test_recover_drops_a_damaged_chunk_and_salvages_the_rest(session, tmp_path):
    path, datas = session
    bad = _flip(path, _offset_in_chunk(path), tmp_path / "badchunk.mcap")
    with pytest.raises(S.SessionFileError, match="recover"):
        S.read_session(bad)
    report = S.recover(bad)
    assert any("chunk" in d for d in report.dropped)
    s = S.read_session(report.output)
    assert 1 <= len(s.good_captures) < 3
    for c in s.good_captures:
        assert s.attachment(c.attachment) == datas[c.pose_index]


def test_resume_copy_refuses_a_damaged_file(session, tmp_path):
    path, _ = session
    bad = _flip(path, _offset_in_attachment(path, S.capture_attachment_name(2, 1)),
                tmp_path / "bad.mcap")
    with SessionRecorder(tmp_path / "resumed.mcap", ManualClock()) as rec, \
            pytest.raises(S.SessionFileError, match="recover"):
        rec.copy_records_from(bad)


def test_resume_copy_keeps_calibration_digest(session, tmp_path):
    path, _ = session
    out = tmp_path / "resumed.mcap"
    with SessionRecorder(out, ManualClock()) as rec:
        rec.add_metadata(S.SESSION_METADATA, {"session_name": "t", "n_poses": "3"})
        rec.copy_records_from(path)
    report = check_integrity(out)
    assert report.ok, report.problems
    assert report.file.attachments[S.CALIBRATION_ATTACHMENT].recorded_sha256 is not None


def test_resume_refuses_a_file_whose_session_metadata_fails_its_digest(session, tmp_path,
                                                                      make_sim_config):
    from acquisition.session import ResumeError, check_resumable

    path, _ = session
    blob = path.read_bytes()
    bad = _flip(path, blob.find(b"n_poses") + 7 + 4, tmp_path / "bad.mcap")
    contents = S.read_session(bad)
    with pytest.raises(ResumeError, match="digest"):
        check_resumable(make_sim_config(), contents)


@pytest.mark.parametrize("name", [S.CALIBRATION_ATTACHMENT, S.capture_attachment_name(0, 1)])
def test_reading_a_damaged_attachment_raises_instead_of_returning_it(session, tmp_path, name):
    path, _ = session
    bad = _flip(path, _offset_in_attachment(path, name), tmp_path / "bad.mcap")
    s = S.read_session(bad)  # messages and metadata are intact
    with pytest.raises(S.SessionFileError, match="fails its CRC"):
        s.attachment(name)
    assert S.read_session(path).attachment(name)  # the intact file reads


def test_decode_refuses_a_session_whose_calibration_is_damaged(session, tmp_path):
    path, _ = session
    bad = _flip(path, _offset_in_attachment(path, S.CALIBRATION_ATTACHMENT),
                tmp_path / "bad.mcap")
    assert main(["decode", str(bad), "--out", str(tmp_path / "lf")]) == 4


def test_files_in_the_old_unchunked_layout_still_read_verify_recover_and_resume(tmp_path):
    from mcap.writer import CompressionType, IndexType, Writer

    old = tmp_path / "old.mcap"
    lfr = _lfr(5)
    with old.open("xb") as f:  # what the recorder wrote before: unchunked, no digests
        w = Writer(f, use_chunking=False, compression=CompressionType.NONE,
                   index_types=IndexType.ATTACHMENT | IndexType.METADATA)
        w.start()
        w.add_metadata(S.SESSION_METADATA, {"session_name": "t", "n_poses": "1"})
        w.add_attachment(5, 5, S.CALIBRATION_ATTACHMENT, S.CALIBRATION_MEDIA_TYPE, CALIBRATION)
        ids = {}
        for topic in (S.TOPIC_POSE, S.TOPIC_CAPTURE):
            sid = w.register_schema(S.TOPIC_SCHEMAS[topic], "jsonschema",
                                    json.dumps(S.SCHEMAS[S.TOPIC_SCHEMAS[topic]]).encode())
            ids[topic] = w.register_channel(topic, "json", sid)
        w.add_message(ids[S.TOPIC_POSE], 9, json.dumps(
            S.pose_in_frame(Pose.identity(), 9)).encode(), 9)
        name = S.capture_attachment_name(0, 1)
        w.add_attachment(10, 10, name, S.LFR_MEDIA_TYPE, lfr)
        w.add_message(ids[S.TOPIC_CAPTURE], 10, json.dumps({
            "pose_index": 0, "attempt": 1, "status": "ok", "attachment": name,
            "sha256": hashlib.sha256(lfr).hexdigest(), "size_bytes": len(lfr)}).encode(), 10)
        w.finish()
    s = S.read_session(old)
    assert s.captured_pose_indices() == {0} and s.attachment(name) == lfr
    assert check_integrity(old).ok, check_integrity(old).problems
    rec = S.recover(old)
    assert S.read_session(rec.output).attachment(name) == lfr and not rec.dropped
    with SessionRecorder(tmp_path / "resumed.mcap", ManualClock()) as r:
        r.add_metadata(S.SESSION_METADATA, {"session_name": "t", "n_poses": "1"})
        r.copy_records_from(old)
    resumed = S.read_session(tmp_path / "resumed.mcap")
    assert resumed.attachment(name) == lfr and resumed.topics[S.TOPIC_POSE].messages == 1
