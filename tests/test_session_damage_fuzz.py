"""Session files damaged at random (byte flips, truncations): every outcome is a clean exit
code, never a traceback, and never silently wrong data — ``info`` exits 4 on every flip
(every byte of the file is covered by a CRC, a digest or the magic), and whatever ``recover``
salvages is bit-identical to what was recorded."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.cli import main
from rlff import session as S
from tests.test_session_file import write_session

N_FLIPS = 120
N_CUTS = 40


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "s.mcap"
    datas = write_session(path, n=3, samples_per_move=5)
    return path, path.read_bytes(), datas


def _salvaged_is_exact(out, datas, blob) -> None:
    try:
        s = S.read_session(out)
    except S.SessionFileError:
        return  # nothing usable salvaged (e.g. the session metadata was hit): said clearly
    for name in s.attachment_names:
        data = s.attachment(name)
        key = S.parse_capture_attachment_name(name)
        if key is not None:
            assert data == datas[key[0]], name
        else:
            assert name == S.CALIBRATION_ATTACHMENT and data in blob


def test_every_flipped_byte_makes_info_exit_4_and_recover_salvages_only_intact_data(
        recorded, tmp_path, capsys):
    path, blob, datas = recorded
    rng = np.random.default_rng(14)
    for k, offset in enumerate(rng.choice(len(blob), N_FLIPS, replace=False)):
        bad = bytearray(blob)
        bad[offset] ^= 1 << int(rng.integers(0, 8))
        p = tmp_path / f"flip_{k}.mcap"
        p.write_bytes(bytes(bad))
        assert main(["info", str(p)]) == 4, f"flip at byte {offset} went unnoticed"
        try:
            report = S.recover(p)
        except S.RecoverError:
            assert offset < 8  # only a flipped magic makes it "not MCAP"
            continue
        _salvaged_is_exact(report.output, datas, blob)
        assert main(["info", str(report.output)]) in (0, 4)
    capsys.readouterr()


def test_every_truncation_is_reported_and_recovers_exactly(recorded, tmp_path, capsys):
    path, blob, datas = recorded
    for k, cut in enumerate(np.linspace(9, len(blob) - 1, N_CUTS).astype(int)):
        p = tmp_path / f"cut_{k}.mcap"
        p.write_bytes(blob[:cut])
        assert main(["info", str(p)]) == 4
        _salvaged_is_exact(S.recover(p).output, datas, blob)
    capsys.readouterr()
