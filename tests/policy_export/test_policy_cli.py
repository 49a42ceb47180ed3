"""``uavlds bundle verify|info``, ``uavlds bench policy`` and ``uavlds export`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

from pe_helpers import SMALL

from uavlds.cli import main
from uavlds.layout import ObservationLayout
from uavlds.learn.checkpoint import write_untrained_checkpoint


def test_verify_ok(small_bundle: Path, capsys) -> None:
    assert main(["bundle", "verify", str(small_bundle)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"OK {small_bundle}") and ObservationLayout(2).hash[:12] in out


def test_verify_tampered_is_one_line_exit_2(small_bundle: Path, capsys) -> None:
    with open(small_bundle / "agent_0.onnx", "ab") as f:
        f.write(b"\0")
    assert main(["bundle", "verify", str(small_bundle)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "agent_0.onnx: sha256 mismatch" in err


def test_info_is_human_readable(small_bundle: Path, capsys) -> None:
    assert main(["bundle", "info", str(small_bundle)]) == 0
    out = capsys.readouterr().out
    for expected in (
        "format 1, verified",
        "imahac",
        ObservationLayout(2).hash,
        "0 stay",
        "unit_m 2.0",
        "agent_0.onnx",
        "fp32 kept",
    ):
        assert expected in out
    assert main(["bundle", "info", "--json", str(small_bundle)]) == 0
    assert json.loads(capsys.readouterr().out)["format_version"] == 1


def test_info_shows_a_failing_bundle(small_bundle: Path, capsys) -> None:
    (small_bundle / "agent_1.onnx").unlink()
    assert main(["bundle", "info", str(small_bundle)]) == 2
    assert "VERIFICATION FAILED" in capsys.readouterr().out


def test_bench_policy_json(small_bundle: Path, capsys) -> None:
    assert main(["bench", "policy", "--bundle", str(small_bundle), "--iters", "200", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["torch_loaded"] is False
    for key in ("batch5_latency_us", "batch1024_per_s", "torch_latency_us"):
        assert result[key] > 0
    assert 0 < result["latency_us"]["median"] <= result["latency_us"]["p99"]


def test_export_needs_an_existing_checkpoint(tmp_path: Path, capsys) -> None:
    assert main(["export", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "b")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_export_checkpoint(tmp_path: Path, capsys) -> None:
    """An untrained checkpoint saved by the learners exports, verifies and acts."""
    path = write_untrained_checkpoint(tmp_path / "run", "maac", SMALL)
    out = tmp_path / "bundles" / "untrained"
    assert main(["export", "--checkpoint", str(path), "--out", str(out), "--fp16", "--note", "test"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["algorithm"] == "maac" and manifest["training"]["note"] == "test"
    assert manifest["training"]["run_config"]["algo_name"] == "maac"
    assert main(["bundle", "verify", str(out)]) == 0
