"""``uavlds compare``: the plan (configs, budget, ablation) and a whole tiny study, resumed."""

import argparse
import json
import shutil

import pytest
import yaml

from uavlds.cli import UserError, main
from uavlds.learn.study import ABLATION_SWITCHES, other_code, plan

WORLD = {"n_uavs": 2, "map_size": 7, "n_buildings": 1, "max_small": 2, "max_big": 0, "episode_steps": 60}
SMALL = {"batch_size": 32, "num_updates": 1, "critic_hidden": 16, "pol_hidden": 16}
CONFIG = {
    "train": {"n_envs": 2, "steps_per_update": 20, "buffer_size": 2000, "eval_episodes": 2},
    "ddpg": SMALL,
    "mappo": {
        "batch_size": 64,
        "rollout_steps": 80,
        "update_epochs": 2,
        "critic_hidden": 16,
        "pol_hidden": 16,
    },
    "imahac": {**SMALL, "attend_heads": 2, "sensor_hidden": 8, "dissim_dim": 8},
    "world": WORLD,
}


def args(tmp_path, **kw) -> argparse.Namespace:
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(kw.pop("config", CONFIG)))
    base = dict(
        algos="ddpg,mappo",
        ablation=False,
        seeds=2,
        budget=400,
        out=str(tmp_path / "out"),
        config=str(path),
        eval_episodes=2,
        eval_seed=5,
        sample=False,
        threads=1,
        device="cpu",
    )
    return argparse.Namespace(**{**base, **kw})


def test_plan_gives_every_run_the_budget_and_its_own_algorithm_section(tmp_path):
    jobs = plan(args(tmp_path))
    # seed-major: a study stopped early has every algorithm
    assert [(j.label, j.seed) for j in jobs] == [("ddpg", 0), ("mappo", 0), ("ddpg", 1), ("mappo", 1)]
    for j in jobs:
        train = j.config["train"]
        assert train["total_steps"] == 400 and train["eval_every"] == 40 and train["checkpoint_every"] == 80
        assert j.run_dir.endswith(f"out/runs/{j.label}_s{j.seed}")
    assert jobs[0].config["algo"]["batch_size"] == 32 and jobs[0].config["algo"]["pi_lr"] == 0.01  # Table 2
    assert jobs[1].config["algo"]["rollout_steps"] == 80


def test_ablation_turns_each_switch_off_in_turn(tmp_path):
    jobs = plan(args(tmp_path, ablation=True, seeds=1))
    labels = [j.label for j in jobs]
    assert labels == ["imahac", *(f"imahac-no_{s}" for s in ABLATION_SWITCHES), "maac"]
    for j in jobs:
        off = {s for s in ABLATION_SWITCHES if not j.config["algo"][s]}
        if j.label == "maac":
            assert off == set(ABLATION_SWITCHES)  # MAAC: all four off
        else:
            assert off == ({j.label.removeprefix("imahac-no_")} if "-no_" in j.label else set())


@pytest.mark.parametrize(
    "change, message",
    [
        ({"algos": "ddpg,dqn"}, "unknown algorithm 'dqn'"),
        ({"config": {**CONFIG, "ddpg": {"attend_heads": 4}}}, "ddpg: .*attend_heads"),
        ({"seeds": 0}, "--seeds"),
    ],
)
def test_bad_input_is_one_user_error(tmp_path, change, message):
    with pytest.raises(UserError, match=message):
        plan(args(tmp_path, **change))


def test_a_study_with_runs_of_other_code_is_refused(tmp_path, capsys):
    jobs = plan(args(tmp_path))
    assert other_code(jobs) == {}
    run = tmp_path / "out" / "runs" / jobs[0].name
    run.mkdir(parents=True)
    lines = [json.dumps({"code": jobs[0].code["hash"]}), json.dumps({"pid": 1})]
    (run / "attempts.jsonl").write_text("\n".join(lines))
    assert other_code(jobs) == {jobs[0].name: {"unknown"}}  # an attempt that did not record its code
    argv = [
        "compare",
        "--algos",
        "ddpg,mappo",
        "--seeds",
        "2",
        "--budget",
        "400",
        "--out",
        str(tmp_path / "out"),
    ]
    assert main([*argv, "--config", str(tmp_path / "study.yaml")]) == 2
    error = capsys.readouterr().err
    assert (
        "1 runs were trained by other code (e.g. ddpg_s0: source unknown" in error and "--mixed-code" in error
    )
    assert not (tmp_path / "out" / "study.json").exists()  # refused before anything was written


def test_the_bar_says_which_runs_are_in_their_final_evaluation(tmp_path, capsys):
    """Issue 25: the study looked stuck while a run, its budget trained, evaluated for minutes."""
    from pathlib import Path

    from uavlds.learn.study import StudyProgress

    jobs = plan(args(tmp_path))
    for job, last in zip(jobs, (400, 120), strict=False):  # ddpg_s0 at its budget, mappo_s0 mid-way
        Path(job.run_dir).mkdir(parents=True)
        (Path(job.run_dir) / "train.csv").write_text(f"env_step,score\n40,0\n{last},0\n")
    progress = StudyProgress(jobs, set())
    try:
        assert progress.bar.n == 520 and "evaluating=1" in progress.bar.postfix
        progress.done(jobs[0], ok=True)
        assert progress.bar.n == 520 and "evaluating=0" in progress.bar.postfix
        assert "runs=1/4" in progress.bar.postfix
    finally:
        progress.close()


def test_lines_printed_while_the_study_runs_go_above_its_bar(tmp_path, capsys):
    """The bar is on stderr; a line printed meanwhile (a note, a message Ray prints) must end
    up there as a whole line, not spliced into the bar."""
    import contextlib

    from uavlds.learn.study import StudyProgress

    progress = StudyProgress(plan(args(tmp_path)), set())
    with contextlib.redirect_stdout(progress):
        print("ddpg_s0: node 1a2b3c4d", end="")
        print(" (10.0.0.7, host), from step 0\nsecond line")
    progress.close()
    out, err = capsys.readouterr()
    lines = err.replace("\r", "\n").splitlines()
    assert (
        out == ""
        and "ddpg_s0: node 1a2b3c4d (10.0.0.7, host), from step 0" in lines
        and "second line" in lines
    )


@pytest.mark.slow
def test_compare_runs_reports_and_resumes_without_retraining(tmp_path, capsys):
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(CONFIG))
    out = tmp_path / "study"
    argv = ["compare", "--algos", "ddpg,mappo", "--seeds", "1", "--budget", "160", "--out", str(out)]
    argv += ["--config", str(path), "--workers", "2", "--eval-episodes", "2"]
    assert main(argv) == 0
    readme = (out / "README.md").read_text()
    assert "| ddpg | 1 |" in readme and "| mappo | 1 |" in readme and "ddpg against" not in readme
    plan_file = json.loads((out / "study.json").read_text())
    assert plan_file["budget"] == 160 and len(plan_file["runs"]) == 2
    # the scripted heuristic flew the same 2 evaluation worlds: a row of its own, and the yardstick
    assert len(plan_file["heuristic"]["score"]) == 2 and "| *scripted heuristic* | – |" in readme
    assert set(plan_file["heuristic_training_eval"]) == {"ddpg", "mappo"}
    # a study from before the heuristic's rows gets them from --report-only (its plan's configs)
    old = {k: v for k, v in plan_file.items() if not k.startswith("heuristic")}
    (out / "study.json").write_text(json.dumps(old))
    assert main(["compare", "--out", str(out), "--report-only"]) == 0
    new = json.loads((out / "study.json").read_text())
    assert new["heuristic"]["score"] == plan_file["heuristic"]["score"]
    assert new["heuristic_training_eval"] == plan_file["heuristic_training_eval"]
    assert "| *scripted heuristic* | – |" in (out / "README.md").read_text()
    capsys.readouterr()
    assert main(argv) == 0  # the same command again: nothing is retrained
    assert "2 already finished; 0 to train" in capsys.readouterr().out
    for run in plan_file["runs"]:
        assert len((out / "runs" / run / "attempts.jsonl").read_text().splitlines()) == 1
    # --sample: every run is evaluated again, with moves drawn from its policy, not retrained
    rows = {run: (out / "runs" / run / "train.csv").read_text() for run in plan_file["runs"]}
    assert main([*argv, "--sample"]) == 0
    assert "0 already finished; 2 to train" in capsys.readouterr().out
    assert "evaluated with moves drawn from its policy" in (out / "README.md").read_text()
    for run in plan_file["runs"]:
        assert (out / "runs" / run / "train.csv").read_text() == rows[run]
        assert json.loads((out / "runs" / run / "result.json").read_text())["job"]["eval_sample"] is True


@pytest.mark.slow
def test_a_study_whose_runs_dir_is_gone_resumes_from_its_kept_files(tmp_path, capsys):
    """OUT/runs/ is not committed; OUT/kept/ is: a clone elsewhere reports and resumes from it."""
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(CONFIG))
    out = tmp_path / "study"
    argv = ["compare", "--algos", "ddpg", "--seeds", "2", "--budget", "160", "--out", str(out)]
    argv += ["--config", str(path), "--workers", "2", "--eval-episodes", "2"]
    assert main(argv) == 0
    kept = sorted(p.name for p in (out / "kept" / "ddpg_s0").iterdir())
    assert "result.json" in kept and "train.csv" in kept and "checkpoint.pt" not in kept
    shutil.rmtree(out / "runs")
    assert main(["compare", "--out", str(out), "--report-only"]) == 0
    assert "| ddpg | 2 |" in (out / "README.md").read_text()
    shutil.rmtree(out / "runs")
    capsys.readouterr()
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "2 finished runs copied back" in printed and "2 already finished; 0 to train" in printed
    for run in ("ddpg_s0", "ddpg_s1"):
        assert len((out / "runs" / run / "attempts.jsonl").read_text().splitlines()) == 1
