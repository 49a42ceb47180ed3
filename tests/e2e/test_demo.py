"""``uavlds demo``: the commands it chains, its refusal without a bundle, and one real flight."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from uavlds.cli import main


def test_dry_run_shows_fly_then_train_export_fly(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["demo", "--dry-run", "--out", str(tmp_path)]) == 0
    (fly,) = capsys.readouterr().out.strip().splitlines()
    assert "sim-bridge eval --bundle" in fly and "bundles/default" in fly and "--airframe jsbsim" in fly

    assert main(["demo", "--train", "--dry-run", "--out", str(tmp_path)]) == 0
    train, export, fly = capsys.readouterr().out.strip().splitlines()
    assert "uavlds train --algo maac --config" in train and "configs/quick.yaml" in train
    assert f"uavlds export --checkpoint {tmp_path / 'train'} --out {tmp_path / 'bundle'} --sample" in export
    assert f"--bundle {tmp_path / 'bundle'}" in fly


def test_without_a_bundle_it_says_how_to_get_one(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["demo", "--bundle", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no policy bundle there" in err and "make demo ARGS=--train" in err


@pytest.mark.slow
def test_demo_flies_a_bundle_and_says_where_the_pictures_are(tmp_path: Path, ferry_bundle: Path) -> None:
    exe = Path(sys.executable).parent / "uavlds"
    proc = subprocess.run(
        [str(exe), "demo", "--bundle", str(ferry_bundle), "--out", str(tmp_path), "--speedup", "10"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "kinematic (1 ep)" in proc.stdout and "jsbsim (1 ep)" in proc.stdout
    for picture in ("top_view.png", "trajectory_3d.png"):
        assert str(tmp_path / "flight" / picture) in proc.stdout
        assert (tmp_path / "flight" / picture).is_file()
