"""results/: the index's table is what the committed files give, and every experiment's runs and
configs are where its scripts and READMEs say."""

import importlib.util
import sys
from pathlib import Path

import pytest

from uavlds.learn.common.config import load_run_config

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"
COMPARE_STUDIES = {
    "imahac-contributions-small-world": ("compare",),
    "imahac-tuned-small-world": ("compare",),
    "six-algorithms-small-world": ("compare",),
    "six-algorithms-800k": ("compare",),
    "world-rules-effect-on-learning": ("reference", "uavlds-v1"),
}
"""`uavlds compare` studies (results folder -> its --out folders): compare keeps their finished
runs in OUT/kept/ itself, not collect.py."""


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"results_{name}", RESULTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


def test_the_index_table_is_what_the_committed_files_give(monkeypatch):
    monkeypatch.chdir(ROOT)
    summary = _script("summary")
    lines = ["| " + " | ".join(summary.HEAD) + " |", "|---" * len(summary.HEAD) + "|"]
    lines += [
        "| " + " | ".join(r.cells()).replace("± nan", "(CI not recorded)") + " |" for r in summary.rows()
    ]
    assert "\n".join(lines) in (RESULTS / "README.md").read_text()


def test_every_experiment_has_its_readme_and_its_runs():
    collect = _script("collect")
    for name, spec in collect.EXPERIMENTS.items():
        assert (RESULTS / name / "README.md").is_file(), name
        runs = spec.get("owns", []) + [r for t in spec.get("tables", []) if t != "<owns>" for r in [t]]
        runs += [r for _, figure_runs, _ in spec.get("figures", []) for r in figure_runs]
        for run in runs:
            assert (RESULTS / run / "train.csv").is_file() and (RESULTS / run / "config.yaml").is_file(), run
    assert sorted(p.parent.name for p in RESULTS.glob("*/README.md")) == sorted(
        [*collect.EXPERIMENTS, "learner-speed", "world-rules-reference-vs-v1", "time-to-score-small-world"]
        + ["time-to-score-paper-world"]
        # ^ benchmarks, no training runs
        + list(COMPARE_STUDIES)
    )


def test_every_compare_study_keeps_what_its_report_is_built_from():
    for name, outs in COMPARE_STUDIES.items():
        for out in outs:
            study = RESULTS / name / out
            assert (study / "study.json").is_file() and (study / "README.md").is_file(), study
            for run in (study / "kept").glob("*"):
                assert all((run / f).is_file() for f in ("result.json", "config.yaml", "train.csv")), run


@pytest.mark.parametrize(
    "config",
    [
        "results/imahac-vs-maac-paper-world/imahac-tuned-no_is.yaml",
        "results/huber-critic-loss/huber.yaml",
        "results/demonstration-worlds/demo2.yaml",
        "results/learner-sanity/quick-nobuildings.yaml",
    ],
)
def test_the_experiments_configs_load_and_differ_from_the_shipped_one_as_documented(config):
    run = load_run_config(ROOT / config, "imahac")
    if "quick" in config:
        assert run.world.n_buildings == 0 and run.world.n_uavs == 2
        return
    assert not run.algo_cfg.importance_sampling and run.algo_cfg.is_beta == 0.4
    assert run.algo_cfg.critic_loss == ("huber" if "huber" in config else "mse")
    assert run.train.demo_envs == (2 if "demo2" in config else 1)


def test_the_six_algorithm_study_reuses_the_contributions_study_s_maac_and_imahac():
    """Its maac and imahac rows are the runs of imahac-contributions-small-world (same config,
    kept, not retrained); MAPPO alone has no demonstration world."""
    six = RESULTS / "six-algorithms-small-world" / "small-world.yaml"
    old = RESULTS / "imahac-contributions-small-world" / "imahac-paper-small.yaml"
    for algo in ("maac", "imahac"):
        new_run, old_run = load_run_config(six, algo).to_dict(), load_run_config(old, algo).to_dict()
        new_run["train"].pop("total_steps"), old_run["train"].pop("total_steps")  # the budget sets it
        old_run["algo"]["precision"] = "bf16"  # as those runs trained (auto on an AVX512-BF16 CPU)
        assert new_run == old_run, algo
    assert {a: load_run_config(six, a).train.demo_envs for a in ("masac", "maddpg", "ddpg", "mappo")} == {
        "masac": 1,
        "maddpg": 1,
        "ddpg": 1,
        "mappo": 0,
    }


def test_the_800k_six_algorithm_study_trains_small_fast_s_maac_and_imahac_and_masac_at_fixed_alpha():
    """Its MAAC and IMAHAC are configs/small-fast.yaml's (in fp32), its MASAC the fixed α = 0.1
    of masac-small-world, every learner 64 wide; MAPPO alone has no demonstration world."""
    study = RESULTS / "six-algorithms-800k" / "config.yaml"
    for algo in ("maac", "imahac"):
        new_run = load_run_config(study, algo).to_dict()
        fast = load_run_config(ROOT / "configs/small-fast.yaml", algo).to_dict()
        fast["algo"]["precision"] = "fp32"  # auto there: fp32 on a CPU without bf16 units
        new_run["train"].pop("total_steps"), fast["train"].pop("total_steps")  # the budget sets it
        assert new_run == fast, algo
    masac = load_run_config(study, "masac").algo_cfg
    alpha_study = load_run_config(RESULTS / "masac-small-world" / "alpha0.1.yaml", "masac").algo_cfg
    assert masac == alpha_study and masac.init_alpha == 0.1 and masac.alpha_lr == 0.0
    runs = {a: load_run_config(study, a) for a in ("masac", "maddpg", "ddpg", "mappo")}
    assert {a: r.train.demo_envs for a, r in runs.items()} == {"masac": 1, "maddpg": 1, "ddpg": 1, "mappo": 0}
    assert all(r.algo_cfg.critic_hidden == r.algo_cfg.pol_hidden == 64 for r in runs.values())
