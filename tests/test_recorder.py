"""Recorder: bit-exact attachments, valid MCAP with CRCs, crash recovery at any byte."""

from __future__ import annotations

import os

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from acquisition.recorder import SessionRecorder
from drivers.base import ArmState, CapturedFile
from drivers.clock import ManualClock
from rlff import session as sf
from rlff.geometry import Pose
from rlff.lytro.container import sha256_hex
from rlff.lytro.container_write import write_lfr
from rlff.session import RecoverError, recover


def _lfr(seed: int, n_bytes: int = 4000) -> bytes:
    raw = np.random.default_rng(seed).integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
    return write_lfr(raw, {"image": {"width": 40, "height": 80}})


def _write_session(path, clock, n=3):
    pose = Pose.from_rotvec(0.4, 0.0, 0.6, np.pi, 0, 0)
    datas = []
    with SessionRecorder(path, clock) as rec:
        rec.add_metadata(sf.SESSION_METADATA, {"session_name": "t", "n_poses": str(n)})
        for k in range(n):
            clock.advance(0.5)
            state = ArmState(pose, 100.0 + k, clock.monotonic_ns(), clock.wall_ns(), False)
            rec.record_arm_state(state, Pose.identity())
            data = _lfr(k)
            datas.append(data)
            cap = CapturedFile(f"IMG_{k:04d}.LFR", data, clock.monotonic_ns(), clock.wall_ns())
            rec.record_capture(k, 1, cap, state, pose, Pose.identity(), {}, 0, "camera")
    return datas


def test_attachments_are_bit_exact_and_crcs_valid(tmp_path):
    path = tmp_path / "s.mcap"
    datas = _write_session(path, ManualClock())
    with path.open("rb") as f:  # the library's own validating stream reader accepts every CRC
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Attachment" for r in records) == 3
    with path.open("rb") as f:
        reader = make_reader(f)
        got = {a.name: a.data for a in reader.iter_attachments()}
        index = reader.get_summary().attachment_indexes
    assert [got[sf.capture_attachment_name(k, 1)] for k in range(3)] == datas
    assert len(index) == 3 and all(i.data_size == len(d) for i, d in zip(index, datas,
                                                                             strict=True))
    s = sf.read_session(path)
    assert [c.event["sha256"] for c in s.good_captures] == [sha256_hex(d) for d in datas]


def test_recorder_never_overwrites(tmp_path):
    path = tmp_path / "s.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        SessionRecorder(path, ManualClock())
    assert path.read_bytes() == b"precious"


def test_recover_salvages_every_complete_capture_at_any_cut(tmp_path):
    full = tmp_path / "full.mcap"
    datas = _write_session(full, ManualClock())
    blob = full.read_bytes()
    first_data = blob.find(b"rlff.session") + 200  # session metadata is written first
    cuts = np.linspace(first_data, len(blob) - 1, 40).astype(int).tolist()
    for cut in cuts:
        broken = tmp_path / f"cut_{cut}.mcap"
        broken.write_bytes(blob[:cut])
        report = recover(broken)
        s = sf.read_session(report.output)
        # every capture whose event was fully written is salvaged bit-exact
        assert len(s.good_captures) >= 3 * (cut - first_data) // (len(blob) - first_data) - 1
        for c in s.good_captures:
            assert s.attachment(c.attachment) == datas[c.pose_index]
        assert not report.was_complete
        os.remove(report.output)
    # a file cut after the last capture's checkpoint keeps all three
    last_cut = blob.rfind(b"\x89MCAP0\r\n")  # before the trailing magic: summary lost
    (tmp_path / "tail.mcap").write_bytes(blob[:last_cut])
    r = recover(tmp_path / "tail.mcap")
    assert sf.read_session(r.output).captured_pose_indices() == {0, 1, 2}


def test_recover_rejects_non_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not an mcap file")
    with pytest.raises(RecoverError, match="not an MCAP file"):
        recover(p)


def test_read_session_explains_incomplete_file(tmp_path):
    full = tmp_path / "full.mcap"
    _write_session(full, ManualClock())
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:-100])
    with pytest.raises(sf.SessionFileError, match="rlff-capture recover"):
        sf.read_session(cut)
