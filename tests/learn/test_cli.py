"""The learner's commands: registration without torch, errors as one line."""

import subprocess
import sys

PY = sys.executable


def test_registering_the_commands_does_not_import_torch():
    code = "import sys, uavlds.cli; uavlds.cli.build_parser(); assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([PY, "-c", code], check=True, timeout=60)


def test_train_with_a_bad_config_prints_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("algo: {lrr: 1}\n")
    res = subprocess.run(
        [
            PY,
            "-m",
            "uavlds.cli",
            "train",
            "--algo",
            "maac",
            "--config",
            str(bad),
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2
    assert "algo.lrr: unknown field" in res.stderr and "Traceback" not in res.stderr
