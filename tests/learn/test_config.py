"""Training config files: sections, presets, and errors that name the field."""

import pytest
import yaml

from uavlds.config import ConfigError
from uavlds.learn.common.config import load_run_config
from uavlds.learn.maac import native_bf16


def _write(tmp_path, data):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_shipped_configs_load(tmp_path):
    for algo in ("imahac", "maac"):
        for name in ("paper", "paper-tuned", "imahac-tuned", "imahac-tuned-fp32", "quick", "small-fast"):
            run = load_run_config(f"configs/{name}.yaml", algo)
            assert run.algo_cfg.fusion_actor == (algo == "imahac")
            assert run.algo_cfg.tt_per == (algo == "imahac")
    paper = load_run_config("configs/paper.yaml", "maac")
    assert (paper.algo_cfg.batch_size, paper.train.buffer_size, paper.algo_cfg.attend_heads) == (
        1024,
        10**6,
        4,
    )
    assert (paper.world.n_uavs, paper.world.episode_steps, paper.train.steps_per_update) == (5, 1000, 250)
    # paper-tuned.yaml: the paper world but for the travel target and the rules it learns on
    # (uavlds-v1, paper.yaml the reference's); the schedule and entropy differ.
    box = load_run_config("configs/paper-tuned.yaml", "maac")
    assert box.world.rewards.travel_target == "box" and paper.world.rewards.travel_target == "hub"
    assert (box.world.rules, paper.world.rules) == ("uavlds-v1", "reference")
    assert box.world == paper.world.__class__(
        **{**vars(paper.world), "rewards": box.world.rewards, "rules": "uavlds-v1"}
    )
    # imahac-tuned.yaml: paper-tuned.yaml (its base) plus IMAHAC's tuned readings
    tuned = load_run_config("configs/imahac-tuned.yaml", "imahac")
    assert tuned.world == box.world and tuned.train == box.train
    assert tuned.algo_cfg == box.algo_cfg.__class__(
        **{
            **vars(load_run_config("configs/paper-tuned.yaml", "imahac").algo_cfg),
            "pre_ln_at": "attention",
            "fusion_skip": True,
            "tt_per_td": "abs",
            "tt_per_floor": 1.0,
            "dissim_shared_grad": False,
            "importance_sampling": True,
            "is_beta": 1.0,
        }
    )
    # imahac-tuned-fp32.yaml: imahac-tuned.yaml with fp32 forced, whatever the CPU
    fp32 = load_run_config("configs/imahac-tuned-fp32.yaml", "imahac")
    assert fp32.algo_cfg.precision == "fp32" and fp32.world == tuned.world and fp32.train == tuned.train
    assert vars(fp32.algo_cfg) == {**vars(tuned.algo_cfg), "precision": "fp32"}


def test_small_fast_is_the_config_whose_time_to_score_was_measured():
    """configs/small-fast.yaml promises the figures of the time-to-score runs: it must be
    exactly their configs (MAAC's w64u2, IMAHAC's w64u2 with imahac-tuned's readings)."""
    measured = "results/time-to-score-small-world/"
    for algo, path in (
        ("maac", measured + "2026-12-21/w64u2.yaml"),
        ("imahac", measured + "2026-12-21-zen3-avx2/w64u2-imahac-tuned.yaml"),
    ):
        shipped, run = load_run_config("configs/small-fast.yaml", algo), load_run_config(path, algo)
        assert (shipped.algo_cfg, shipped.world, shipped.train) == (run.algo_cfg, run.world, run.train)
    imahac = load_run_config("configs/small-fast.yaml", "imahac").algo_cfg
    maac = load_run_config("configs/small-fast.yaml", "maac").algo_cfg
    assert (imahac.critic_hidden, imahac.num_updates, imahac.pre_ln_at, imahac.importance_sampling) == (
        64,
        2,
        "attention",
        True,
    )
    assert not maac.tt_per and not maac.importance_sampling and maac.pre_ln_at == "head"


def test_a_switch_can_be_turned_off_for_an_ablation(tmp_path):
    run = load_run_config(_write(tmp_path, {"algo": {"tt_per": False}}), "imahac")
    assert not run.algo_cfg.tt_per and run.algo_cfg.dissimilarity


def test_an_algorithm_section_can_change_the_schedule_for_that_algorithm_only(tmp_path):
    data = {
        "train": {"n_envs": 4, "demo_envs": 1, "buffer_size": 5000},
        "maac": {"batch_size": 64},
        "mappo": {"rollout_steps": 400, "train": {"demo_envs": 0}},
    }
    path = _write(tmp_path, data)
    maac, mappo = load_run_config(path, "maac"), load_run_config(path, "mappo")
    assert (maac.train.demo_envs, mappo.train.demo_envs) == (1, 0)
    assert maac.train.buffer_size == mappo.train.buffer_size == 5000
    assert (maac.algo_cfg.batch_size, mappo.algo_cfg.rollout_steps) == (64, 400)
    assert load_run_config(_write(tmp_path, {**data, "mappo": {}}), "mappo").train.demo_envs == 1
    with pytest.raises(ConfigError, match="mappo.train: expected a mapping"):
        load_run_config(_write(tmp_path, {**data, "mappo": {"train": 3}}), "mappo")
    with pytest.raises(ConfigError, match="maac: expected a mapping"):
        load_run_config(_write(tmp_path, {**data, "maac": [1]}), "maac")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"algo": {"lr": 0.1}}, "algo.lr: unknown field"),
        ({"train": {"stepz": 1}}, "train.stepz: unknown field"),
        ({"world": {"n_uav": 3}}, "n_uav: unknown field"),
        ({"trian": {}}, "trian: unknown section"),
        ({"algo": {"tt_per": 1}}, "algo.tt_per: must be true or false"),
        ({"algo": {"batch_size": 1.5}}, "algo.batch_size: must be an integer"),
        ({"train": {"n_envs": 0}}, "train.n_envs: must be positive"),
        ({"train": {"eval_sampled": 1}}, "train.eval_sampled: must be true or false"),
        ({"algo": {"precision": "fp16"}}, "algo.precision: must be one of auto, bf16, fp32"),
    ],
)
def test_bad_keys_and_values_name_the_field(tmp_path, data, message):
    with pytest.raises(ConfigError, match=message):
        load_run_config(_write(tmp_path, data), "imahac")


def test_a_field_of_maac_in_algo_tells_a_baseline_where_it_goes(tmp_path):
    """configs/paper.yaml's algo: section is MAAC's; under --algo masac the error says why."""
    with pytest.raises(ConfigError, match=r"algo.attend_heads: unknown field for masac .*own sections"):
        load_run_config(_write(tmp_path, {"algo": {"attend_heads": 4}}), "masac")


def test_a_config_can_start_from_a_base_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "base.yaml").write_text(
        yaml.safe_dump(
            {
                "train": {"n_envs": 3, "buffer_size": 5000},
                "algo": {"batch_size": 64},
                "world": {"n_uavs": 3, "rewards": {"travel_target": "box", "collision": -7.0}},
            }
        )
    )
    child = tmp_path / "sub" / "child.yaml"
    child.write_text(
        yaml.safe_dump(
            {
                "base": "../base.yaml",
                "algo": {"pre_ln_at": "attention"},
                "world": {"rewards": {"collision": -9.0}},
            }
        )
    )
    run = load_run_config(child, "imahac")
    assert (run.train.n_envs, run.train.buffer_size, run.algo_cfg.batch_size) == (3, 5000, 64)
    assert run.algo_cfg.pre_ln_at == "attention" and run.world.n_uavs == 3
    # nested mappings merge key by key: the child's collision reward, the base's travel target
    assert (run.world.rewards.collision, run.world.rewards.travel_target) == (-9.0, "box")


def test_a_base_chain_that_loops_or_names_no_file_is_a_config_error(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="comes back"):
        load_run_config(tmp_path / "a.yaml", "maac")
    (tmp_path / "c.yaml").write_text("base: missing.yaml\n")
    with pytest.raises(ConfigError, match="missing.yaml: cannot read"):
        load_run_config(tmp_path / "c.yaml", "maac")
    (tmp_path / "d.yaml").write_text("base: [1, 2]\n")
    with pytest.raises(ConfigError, match="base: expected a file name"):
        load_run_config(tmp_path / "d.yaml", "maac")
    (tmp_path / "list.yaml").write_text("- a\n- b\n")
    (tmp_path / "e.yaml").write_text("base: list.yaml\nalgo: {tau: 0.01}\n")
    with pytest.raises(ConfigError, match="list.yaml: a base: file must be a mapping"):
        load_run_config(tmp_path / "e.yaml", "maac")


def test_precision_auto_becomes_what_this_cpu_multiplies_natively(tmp_path):
    """auto is resolved when the config is built, so config.yaml records what a run used."""
    run = load_run_config(_write(tmp_path, {}), "imahac")
    assert run.algo_cfg.precision == ("bf16" if native_bf16() else "fp32")
    assert run.to_dict()["algo"]["precision"] == run.algo_cfg.precision
    for explicit in ("bf16", "fp32"):
        run = load_run_config(_write(tmp_path, {"algo": {"precision": explicit}}), "imahac")
        assert run.algo_cfg.precision == explicit
