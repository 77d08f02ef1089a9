"""What outside users check: every converted dataset loads with LeRobot (PyAV backend), iterates
through a DataLoader, and `lerobot-doctor check` reports no FAIL; the report and summary agree."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from converters.rh20t.convert import summary
from lerobot_kepler.spec import features as kf


@pytest.mark.parametrize("cfg", range(1, 8))
def test_loads_and_iterates(converted_root, cfg):
    """Load with PyAV and iterate a DataLoader over each episode's first and last frames (LeRobot
    decodes video per item, ~0.1 s each: all frames are decoded once in test_values instead)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = converted_root / f"rh20t_cfg{cfg}"
    dataset = LeRobotDataset(f"local/rh20t_cfg{cfg}", root=root, video_backend="pyav")
    assert dataset.meta.robot_type in {"flexiv", "ur5", "franka", "kuka"}
    assert len(dataset) == dataset.meta.total_frames > 0
    ends = sorted({i for ep in range(dataset.meta.total_episodes) for i in (
        dataset.meta.episodes[ep]["dataset_from_index"], dataset.meta.episodes[ep]["dataset_to_index"] - 1)})
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, ends), batch_size=4, num_workers=0)
    seen = []
    for batch in loader:
        assert batch[kf.IMAGE].shape[1:] == (3, 96, 128)
        assert batch[kf.EE_WINDOW].shape[1:] == (13, 13)
        assert batch[kf.SOURCE_TIMESTAMP_MS].dtype == torch.int64
        assert torch.isfinite(batch[kf.STATE]).all()
        seen.extend(batch["index"].tolist())
    assert seen == ends


def _doctor() -> str:
    found = shutil.which("lerobot-doctor") or str(Path(sys.executable).with_name("lerobot-doctor"))
    if not Path(found).exists():
        pytest.fail("lerobot-doctor is not installed (pip install -e '.[test]')")
    return found


# lerobot-doctor 0.2.0 crashes (TypeError in checks/anomalies.py _check_constant_observations) when
# a row of a 2-D feature is constant over a whole dataset: cfg5 (no F/T sensor) has an all-zero
# (13, 13) ee_window by the data contract. Strict xfail: it flips when the contract or doctor changes.
DOCTOR_2D_CRASH = pytest.mark.xfail(strict=True, reason="lerobot-doctor 0.2.0 crashes on a constant 2-D feature")


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [1, 2, 3, 4, pytest.param(5, marks=DOCTOR_2D_CRASH), 6, 7])
def test_lerobot_doctor_has_no_fail(converted_root, cfg):
    root = converted_root / f"rh20t_cfg{cfg}"
    result = subprocess.run([_doctor(), "check", str(root), "--json"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    verdict = json.loads(result.stdout)
    failing = [c["name"] for c in verdict["checks"] if c["severity"] == "FAIL"]
    assert verdict["overall_severity"] in ("PASS", "WARN") and not failing, failing


def test_report_and_summary(converted_root):
    report = json.loads((converted_root / "conversion_report.json").read_text())
    counts = summary(report)
    assert sorted(counts) == list(range(1, 8))
    for cfg, row in counts.items():
        info = json.loads((converted_root / f"rh20t_cfg{cfg}" / "meta/info.json").read_text())
        assert (row["episodes"], row["frames"]) == (info["total_episodes"], info["total_frames"])
        assert row["scenes"] == row["converted"] + sum(row["skipped"].values())
    assert all(s["status"] in ("converted", "skipped") for s in report["scenes"])
    assert all(s.get("reason") for s in report["scenes"] if s["status"] == "skipped")
