"""The report generator on hand-made metric files: statistics, tables, figures."""

import csv
import json
import math

import numpy as np
import pytest
from scipy import stats

from uavlds.learn.report import mean_ci, welch, write_report

LABELS = ("imahac", "ddpg")
# per-seed Score means: imahac 1, 2, 3 (mean 2, s = 1); ddpg 0, 0.5, 1 (mean 0.5, s = 0.5)
SCORES = {"imahac": [1.0, 2.0, 3.0], "ddpg": [0.0, 0.5, 1.0]}


def test_mean_ci_on_a_known_sample():
    mean, half, n = mean_ci([1.0, 2.0, 3.0])
    # t_{0.975, 2} = 4.302653 ; s = 1 ; half = 4.302653 / sqrt(3)
    assert (mean, n) == (2.0, 3) and half == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    assert math.isnan(mean_ci([5.0])[1]) and mean_ci([5.0])[0] == 5.0
    assert mean_ci([1.0, float("nan"), 3.0])[2] == 2  # undefined values are left out


def test_welch_matches_the_formula():
    a, b = [1.0, 2.0, 3.0], [0.0, 0.5, 1.0]
    va, vb = np.var(a, ddof=1) / 3, np.var(b, ddof=1) / 3
    t_hand = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 2)  # Welch-Satterthwaite
    t, p = welch(a, b)
    assert t == pytest.approx(t_hand) and p == pytest.approx(2 * stats.t.sf(abs(t_hand), df))
    assert all(math.isnan(x) for x in welch([1.0], b)) and all(
        math.isnan(x) for x in welch([1.0, 1.0], [2.0, 2.0])
    )


TRAIN = {"n_envs": 2, "steps_per_update": 10, "eval_every": 500, "eval_episodes": 1, "eval_seed": 7}


def _episodes(score: float) -> dict:
    """Two evaluation episodes whose mean Score is ``score`` (small boxes only)."""
    keys = ("return_per_agent", "return_sum", "building_collisions", "uav_collisions", "boundary_collisions")
    ep = {k: [10 * score - 1, 10 * score + 1] for k in keys}
    ep.update(
        small_delivered=[score - 0.5, score + 0.5], big_delivered=[0.0, 0.0], score=[score - 0.5, score + 0.5]
    )
    ep["ship_time_s"] = [None, 12.0]
    return ep


@pytest.fixture
def study(tmp_path):
    runs = []
    for lab in LABELS:
        for seed, score in enumerate(SCORES[lab]):
            name = f"{lab}_s{seed}"
            runs.append(name)
            d = tmp_path / "runs" / name
            d.mkdir(parents=True)
            result = {
                "label": lab,
                "algo": lab,
                "seed": seed,
                "env_steps": 1000,
                "train_episodes": 5,
                "collect_s_per_episode": 1.0,
                "update_s_per_episode": 2.0 + seed,
                "train_s_per_episode": 3.0 + seed,
                "eval": _episodes(score),
            }
            (d / "result.json").write_text(json.dumps(result))
            for name, factor in (("eval.csv", 1.0), ("eval_sampled.csv", 2.0)):
                with open(d / name, "w", newline="") as f:
                    w = csv.writer(f)
                    w.writerow(["env_step", "episode", "return_sum", "score"])
                    for step in (500, 1000):
                        w.writerow([step, 1, factor * score * step / 100, factor * score * step / 1000])
    world = {"n_uavs": 2, "map_size": 7, "n_buildings": 1, "max_small": 3, "max_big": 0, "episode_steps": 200}
    plan = {
        "title": "hand-made",
        "labels": [*LABELS, "maac"],  # maac planned, never finished
        "seeds": 3,
        "budget": 1000,
        "eval_episodes": 2,
        "eval_seed": 1,
        "reference": "imahac",
        "ablation": False,
        "configs": {lab: {"world": world, "train": TRAIN} for lab in LABELS},
        "runs": [*runs, "maac_s0"],
        "command": "uavlds compare --out x",
        "heuristic": _episodes(4.0),
        "heuristic_training_eval": {"imahac": 4.0, "ddpg": 4.0},
    }
    (tmp_path / "study.json").write_text(json.dumps(plan))
    (tmp_path / "notes.md").write_text("## What it shows\n\nHand-made numbers.")
    return tmp_path


def test_report_tables_and_figures(study):
    readme = write_report(study).read_text()
    half = 4.302653 / math.sqrt(3)
    assert (
        f"| imahac | 3 | 20.00 ± {10 * half:.2f} | 2.00 ± {half:.2f} | 0.00 ± 0.00 | 2.00 ± {half:.2f} |"
        in readme
    )
    assert "| ddpg | 3 |" in readme and "1 planned runs have no result yet" in readme
    assert "by mean Score: imahac > ddpg" in readme and "Hand-made numbers." in readme
    for fig in ("curves", "deliveries", "runtime_collisions"):
        png = study / "figures" / f"{fig}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{fig}.png" in readme
    with open(study / "summary.csv") as f:
        rows = {(r["label"], r["metric"]): r for r in csv.DictReader(f)}
    assert float(rows["imahac", "score"]["ci95"]) == pytest.approx(half, rel=1e-5)
    assert float(rows["ddpg", "update_s_per_episode"]["mean"]) == pytest.approx(3.0)
    with open(study / "significance.csv") as f:
        sig = {(r["other"], r["metric"]): r for r in csv.DictReader(f)}
    assert float(sig["ddpg", "score"]["p"]) == pytest.approx(
        welch(SCORES["imahac"], SCORES["ddpg"])[1], rel=1e-5
    )
    assert float(sig["ddpg", "score"]["difference"]) == pytest.approx(1.5)
    with open(study / "per_run.csv") as f:
        assert len(list(csv.DictReader(f))) == 6
    assert "identical in every metric" not in readme
    # the heuristic's row: its mean over its 2 episodes (scores 3.5, 4.5: half-width 12.706 * 0.5)
    assert f"| *scripted heuristic* | – | 40.00 ± {12.7062 * 1:.2f} | 4.00 ± {12.7062 * 0.5:.2f} |" in readme
    assert "Score as a share of the scripted heuristic's (4.00): imahac 50%, ddpg 12%" in readme
    assert "greedy evaluations during training" in readme  # the study's final evaluation is greedy
    # half the heuristic's 4.0 on the training-evaluation worlds: greedy scores score x step / 1000
    assert "| imahac | 4.00 | 2 of 3 | –, 1,000, 1,000 | 1,000 |" in readme
    assert "| ddpg | 4.00 | 0 of 3 | –, –, – | – |" in readme
    for name in ("summary.csv", "significance.csv", "per_run.csv"):
        assert b"\r" not in (study / name).read_bytes()  # one line ending, as the training CSVs


def test_rows_identical_in_every_metric_are_flagged():
    """An ablation whose budget ran no update round reports the same numbers for every switch."""
    from uavlds.learn.report import METRICS, identical_rows

    same = {k: (1.0, 0.5, 3) for k, _ in METRICS}
    summary = {"imahac": same, "no_fusion": dict(same), "maac": {**same, "score": (2.0, 0.5, 3)}}
    assert identical_rows(summary, ["imahac", "no_fusion", "maac"]) == [["imahac", "no_fusion"]]
    assert identical_rows(summary, ["imahac", "maac"]) == []


def test_a_sampling_study_plots_the_sampled_evaluations_during_training(study):
    from uavlds.learn.report import curve_file, load_curves, load_study

    plan = json.loads((study / "study.json").read_text())
    (study / "study.json").write_text(json.dumps({**plan, "eval_sample": True}))
    readme = write_report(study).read_text()
    assert "sampled evaluations during training" in readme
    assert "| imahac | 4.00 | 3 of 3 | 1,000, 500, 500 | 500 |" in readme  # twice the greedy scores
    plan, _ = load_study(study)
    assert curve_file(study, plan) == "eval_sampled.csv"
    steps, values = load_curves(study, plan, "score", "eval_sampled.csv")["imahac"]
    assert steps.tolist() == [500, 1000] and values[:, 1].tolist() == [2.0, 4.0, 6.0]  # 2 x the greedy
    (study / "runs" / "ddpg_s1" / "eval_sampled.csv").unlink()  # one run without them: greedy for all
    assert curve_file(study, plan) == "eval.csv"


def test_time_to_half_the_heuristic_leaves_out_rows_without_a_goal(study):
    """A heuristic that scores nothing on the training-evaluation worlds sets no goal (half of
    0 would be 'reached' by any run); a study from before the reference has no such section."""
    from uavlds.learn.report import first_reached, load_study

    plan, _ = load_study(study)
    assert set(first_reached(study, {**plan, "heuristic_training_eval": {"imahac": 0.0, "ddpg": 4.0}})) == {
        "ddpg"
    }
    plan.pop("heuristic_training_eval")
    (study / "study.json").write_text(json.dumps(plan))
    assert first_reached(study, plan) == {} and "Time to half" not in write_report(study).read_text()
