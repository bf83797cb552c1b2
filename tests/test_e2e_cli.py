"""End to end through the real CLI in subprocesses: the shipped demo config, and a writer
killed with SIGKILL, recovered and resumed until every pose is captured exactly once."""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml
from mcap.reader import make_reader

from rlff import session as sf
from rlff.lytro.container import read_lfr, sha256_hex
from tests.conftest import REPO_ROOT, sim_config

CLI = [sys.executable, "-m", "acquisition.cli"]


def _cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=REPO_ROOT,
                          timeout=timeout)


def _only_mcap(folder: Path) -> Path:
    files = sorted(folder.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def test_demo_config_session_reads_back_with_plain_mcap_reader(tmp_path):
    proc = _cli("run", "configs/sim_demo.yaml", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    path = _only_mcap(tmp_path)
    demo = yaml.safe_load((REPO_ROOT / "configs/sim_demo.yaml").read_text())
    n_poses = demo["trajectory"]["n_poses"]
    events, attachments, poses = [], {}, 0
    with path.open("rb") as f:
        reader = make_reader(f)
        for _s, channel, msg in reader.iter_messages():
            if channel.topic == sf.TOPIC_CAPTURE:
                events.append(json.loads(msg.data))
            elif channel.topic == sf.TOPIC_POSE:
                poses += 1
        for a in reader.iter_attachments():
            attachments[a.name] = a.data
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    # every planned pose captured (the demo's on-line check may add re-captures)
    assert {e["pose_index"] for e in events if e["status"] == "ok"} == set(range(n_poses))
    for e in events:
        data = attachments[e["attachment"]]
        assert sha256_hex(data) == e["sha256"] and len(data) == e["size_bytes"]
        read_lfr(data, verify=True)  # every container SHA-1 checks out
    assert poses >= n_poses
    assert "config_yaml" in meta[sf.SESSION_METADATA]
    assert sf.CALIBRATION_ATTACHMENT in attachments
    info = _cli("info", str(path))
    assert info.returncode == 0 and "all captures verified" in info.stderr + info.stdout


def _start_slow_session(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, Path]:
    """A 6-pose CLI session slow enough (0.3 s per exposure) to be interrupted part-way."""
    cfg = sim_config(tmp_path, camera={"exposure_latency_s": 0.3},
                     trajectory={"n_poses": 6})
    cfg_path = tmp_path / "slow.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    proc = subprocess.Popen([*CLI, "run", str(cfg_path), "--out", str(out)], cwd=REPO_ROOT,
                            stderr=subprocess.PIPE, text=True)
    return proc, cfg_path, out


def test_kill_9_then_recover_then_resume_captures_every_pose_once(tmp_path):
    proc, cfg_path, out = _start_slow_session(tmp_path)
    deadline = time.monotonic() + 120
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.startswith("pose 3/6") or time.monotonic() > deadline:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    broken = _only_mcap(out)
    assert not sf.is_complete(broken)

    rec = _cli("recover", str(broken))
    assert rec.returncode == 0, rec.stderr
    recovered = broken.with_name(broken.stem + ".recovered.mcap")
    captured_before = sf.read_session(recovered).captured_pose_indices()
    assert {0, 1, 2} <= captured_before and len(captured_before) < 6

    res = _cli("run", str(cfg_path), "--resume", str(recovered))
    assert res.returncode == 0, res.stderr
    final = sorted(out.glob("*-resumed1.mcap"))[0]
    s = sf.read_session(final)
    counts = collections.Counter(c.pose_index for c in s.good_captures)
    assert counts == {n: 1 for n in range(6)}
    for c in s.good_captures:
        assert sha256_hex(s.attachment(c.attachment)) == c.event["sha256"]
    assert len(set(s.attachment_names)) == len(s.attachment_names)


def test_ctrl_c_stops_cleanly_with_a_complete_file_and_resume_hint(tmp_path):
    proc, cfg_path, out = _start_slow_session(tmp_path)
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.startswith("pose 2/6"):
            break
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == 130
    assert "--resume" in rest
    path = _only_mcap(out)
    assert sf.is_complete(path)
    s = sf.read_session(path)
    assert "interrupted" in [e["kind"] for e in s.events]
    assert 2 <= len(s.captured_pose_indices()) < 6
