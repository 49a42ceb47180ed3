"""Evaluation, the metric table and the env command lines."""

import json
from pathlib import Path

import numpy as np
import pytest

from uavlds.cli import main
from uavlds.config import WorldConfig
from uavlds.evaluation import METRICS, RandomPolicy, evaluate, format_table

SHORT = WorldConfig(episode_steps=40)


class Forward:
    """A fleet that always flies +x (deterministic, unlike the random policy whose draws follow the batch)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.ones(obs.shape[:2], np.int64)


def test_episodes_do_not_depend_on_the_batch() -> None:
    x = evaluate(Forward(), SHORT, episodes=5, seed=2, n_envs=1)
    y = evaluate(Forward(), SHORT, episodes=5, seed=2, n_envs=3)
    z = evaluate(Forward(), SHORT, episodes=5, seed=3, n_envs=3)
    for key in ("return_sum", "boundary_collisions", "episode_steps"):
        np.testing.assert_array_equal(x.episodes[key], y.episodes[key])
    assert not np.array_equal(x.episodes["return_sum"], z.episodes["return_sum"])


def test_summary_and_table() -> None:
    res = evaluate(RandomPolicy(0), SHORT, episodes=3, seed=0, n_envs=2, name="random")
    s = res.summary()
    assert set(s) == {k for k, _ in METRICS}
    assert s["episode_steps"]["mean"] == 40 and s["episode_steps"]["ci95"] == 0.0
    assert s["score"]["n"] == 3
    table = format_table({"random": res, "again": res})
    assert "random (3 ep)" in table and "again (3 ep)" in table
    assert "Score" in table and "UAV-UAV collisions" in table
    json.dumps(res.to_dict(), allow_nan=False)


def test_eval_cli_json(capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", "--policy", "heuristic", "--policy", "random", "--episodes", "2", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    doc = json.loads(out[-1])
    assert set(doc["results"]) == {"heuristic", "random"}
    assert (
        doc["results"]["heuristic"]["metrics"]["score"]["mean"]
        > doc["results"]["random"]["metrics"]["score"]["mean"]
    )


def test_eval_cli_user_errors(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    assert main(["eval", "--episodes", "2"]) == 2
    assert "give a policy" in capsys.readouterr().err
    assert main(["eval", "--bundle", str(tmp_path / "nope")]) == 2
    assert "not a directory" in capsys.readouterr().err
    (tmp_path / "bad.yaml").write_text("n_uavs: 0\n")
    assert main(["eval", "--policy", "random", "--config", str(tmp_path / "bad.yaml")]) == 2
    assert "n_uavs" in capsys.readouterr().err


def test_render_png_and_gif(tmp_path: Path) -> None:
    assert main(["render", "--policy", "heuristic", "--out", str(tmp_path / "e.png"), "--steps", "30"]) == 0
    assert (tmp_path / "e.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["render", "--policy", "random", "--out", str(tmp_path / "e.gif"), "--steps", "5"]) == 0
    assert (tmp_path / "e.gif").read_bytes()[:3] == b"GIF"
    assert main(["render", "--policy", "random", "--out", str(tmp_path / "e.txt")]) == 2


def test_bench_env_json(capsys: pytest.CaptureFixture) -> None:
    assert main(["bench", "env", "--n-envs", "1", "8", "--seconds", "0.05", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(doc["agent_steps_per_s"]) == {"1", "8"} and doc["peak_rss_mb"] > 0
    assert all(v > 0 for v in doc["agent_steps_per_s"].values())


def test_eval_checkpoint_and_its_bundle_side_by_side(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A learner checkpoint and the bundle exported from it act the same: same table rows."""
    pytest.importorskip("torch")
    pytest.importorskip("onnxruntime")
    from policy_export.export import export_checkpoint
    from uavlds.learn.checkpoint import write_untrained_checkpoint

    ckpt = write_untrained_checkpoint(tmp_path / "ck.pt", algo="maac")
    export_checkpoint(ckpt, tmp_path / "bundle")
    argv = [
        "eval",
        "--checkpoint",
        str(ckpt),
        "--bundle",
        str(tmp_path / "bundle"),
        "--episodes",
        "2",
        "--json",
    ]
    assert main([*argv, "--config", str(_short_config(tmp_path))]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ck, bd = (doc["results"][k]["metrics"] for k in ("checkpoint:ck.pt", "bundle:bundle"))
    for key in ("return_sum", "score", "boundary_collisions"):
        assert ck[key]["mean"] == pytest.approx(bd[key]["mean"], abs=1e-3)


def _short_config(tmp_path: Path) -> Path:
    from uavlds.config import save_config

    save_config(SHORT, tmp_path / "short.yaml")
    return tmp_path / "short.yaml"


def test_records_from_elsewhere_share_the_table() -> None:
    """The SITL harness builds results from its own episodes and prints them beside ours."""
    from uavlds.evaluation import EvalResult, episode_record
    from uavlds.world import EVENTS

    counts = np.zeros(len(EVENTS))
    counts[EVENTS.index("small_delivered")] = 4
    counts[EVENTS.index("big_delivered")] = 2
    rec = episode_record(np.array([1.0, 3.0]), counts, steps=100, shipped_all=False, dt_s=0.5)
    assert rec["score"] == 7.0 and rec["return_sum"] == 4.0 and np.isnan(rec["ship_time_s"])
    sitl = EvalResult.from_records("sitl", [rec, rec])
    kin = evaluate(Forward(), SHORT, episodes=2, seed=0, n_envs=2, name="kinematic")
    table = format_table({"kinematic": kin, "sitl": sitl})
    row = next(line for line in table.splitlines() if line.startswith("Score"))
    assert row.rstrip().endswith("7.0 ± 0.0")
    wall = next(line for line in table.splitlines() if line.startswith("wall-clock"))
    assert wall.rstrip().endswith("-")


def test_eval_of_a_checkpoint_uses_its_training_world(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Without --config, a checkpoint is evaluated in the world it was trained in, and two
    checkpoints of different worlds need --config."""
    pytest.importorskip("torch")
    from uavlds.learn.checkpoint import write_untrained_checkpoint

    short = write_untrained_checkpoint(tmp_path / "short.pt", algo="maac", world=SHORT)
    default = write_untrained_checkpoint(tmp_path / "default.pt", algo="maac")
    assert main(["eval", "--checkpoint", str(short), "--episodes", "2", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["results"]["checkpoint:short.pt"]["metrics"]["episode_steps"]["mean"] <= 40
    assert main(["eval", "--checkpoint", str(short), "--checkpoint", str(default), "--episodes", "1"]) == 2
    assert "--config" in capsys.readouterr().err
