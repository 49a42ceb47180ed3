"""Demonstration worlds (``train.demo_envs``): the heuristic flies them, the replay learns from them."""

import csv

import numpy as np
import pytest
import yaml

from uavlds.config import ConfigError
from uavlds.env import VectorEnv
from uavlds.heuristic import HeuristicPolicy
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.trainer import Trainer


def _config(tiny_config, algo="imahac", **train):
    data = yaml.safe_load(tiny_config.read_text())
    data["train"].update(train)
    if algo != "imahac":
        del data["algo"]  # TINY's network sizes are MAAC's fields
    path = tiny_config.parent / f"demo-{algo}-{train.get('demo_envs')}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_demo_worlds_fly_the_heuristic_into_the_replay(tiny_config, tmp_path):
    run = load_run_config(_config(tiny_config, demo_envs=1), "imahac")
    trainer = Trainer(run, seed=5, out=tmp_path / "run", progress=False)
    trainer.train(240)  # 120 steps of each of the 2 worlds: 2 episodes each
    trainer.close()

    # World 0 alone, replayed with the heuristic: the worlds of a VectorEnv are independent,
    # so its transitions must be exactly the ones the trainer stored for world 0.
    env = VectorEnv(2, run.world, seed=5)
    heuristic = HeuristicPolicy(env.world)
    obs = env.reset()
    expected_obs, expected_act, expected_ends = [], [], 0
    for _ in range(120):
        a = heuristic.act()
        a[1] = 0
        expected_obs.append(obs[0].copy())
        expected_act.append(a[0].copy())
        obs, _, term, trunc, _ = env.step(a)
        expected_ends += int(term[0] or trunc[0])
    buf = trainer.buffer
    np.testing.assert_array_equal(buf.act[0:240:2], np.array(expected_act))
    np.testing.assert_allclose(buf.obs[0:240:2], np.array(expected_obs), rtol=0, atol=0)

    # World 0's episodes go to demo.csv (the heuristic ships both boxes early), not train.csv.
    demo = _rows(tmp_path / "run" / "demo.csv")
    assert len(demo) == expected_ends >= 2
    assert all(r["small_delivered"] == "2" and r["completed"] == "1" for r in demo)
    assert trainer.episode == len(_rows(tmp_path / "run" / "train.csv")) == 2  # world 1: 60 steps each


def test_demo_worlds_resume_like_an_uninterrupted_run(tiny_config, tmp_path):
    run = load_run_config(_config(tiny_config, demo_envs=1), "imahac")
    full = Trainer(run, seed=2, out=tmp_path / "full", progress=False)
    full.train(400)
    full.close()
    part = Trainer(run, seed=2, out=tmp_path / "part", progress=False)
    part.train(200)
    part.close()
    resumed = Trainer(run, seed=2, out=tmp_path / "part", resume=True, progress=False)
    resumed.train(400)
    resumed.close()
    assert _rows(tmp_path / "part" / "demo.csv") == _rows(tmp_path / "full" / "demo.csv")
    np.testing.assert_array_equal(resumed.buffer.act, full.buffer.act)


def test_demo_worlds_need_an_off_policy_learner_and_a_policy_world(tiny_config, tmp_path):
    with pytest.raises(ConfigError, match="mappo learns on-policy"):
        run = load_run_config(_config(tiny_config, "mappo", demo_envs=1), "mappo")
        Trainer(run, 0, tmp_path / "m", progress=False)
    with pytest.raises(ConfigError, match="train.demo_envs: 2 of 2 worlds"):
        load_run_config(_config(tiny_config, demo_envs=2), "imahac")
