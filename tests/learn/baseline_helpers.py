"""Shared pieces of the baselines' tests: the tiny world and a short training run."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
import yaml

from uavlds.evaluation import RandomPolicy, evaluate
from uavlds.learn.common.config import run_config_from_dict
from uavlds.learn.common.trainer import Trainer

SMALL_NETS = {"batch_size": 256, "num_updates": 4, "critic_hidden": 64, "pol_hidden": 64}
"""Networks and batches small enough for a 2-core test machine (algo section per learner)."""
TINY_ALGO = {
    # Table 2's learning rate 0.01 did not learn DDPG on the tiny world in 10k steps (it
    # crashed into the building 25 times an episode); 0.001 does: the test checks the
    # implementation, the study keeps Table 2's value.
    "ddpg": {**SMALL_NETS, "pi_lr": 1e-3, "q_lr": 1e-3, "tau": 0.005},
    "maddpg": SMALL_NETS,
    "masac": SMALL_NETS,
    "mappo": {
        "batch_size": 256,
        "rollout_steps": 400,
        "update_epochs": 10,
        "critic_hidden": 64,
        "pol_hidden": 64,
    },
}


LEARNING_WORLD = Path(__file__).with_name("learning-world.yaml")
"""The world and schedule the learning bars were measured on (2 UAVs, small boxes only,
200-step episodes, uavlds-v1 rules: walls cost -10)."""


def tiny_config(algo: str, steps: int) -> dict:
    """:data:`LEARNING_WORLD` with ``steps`` env steps and the algorithm's small networks; no
    evaluations in training."""
    data = yaml.safe_load(LEARNING_WORLD.read_text())
    data["algo"] = copy.deepcopy(TINY_ALGO[algo])
    data["train"].update(total_steps=steps, eval_every=0, checkpoint_every=0, eval_episodes=0)
    return data


class Greedy:
    """An algorithm's greedy policy for :func:`uavlds.evaluation.evaluate`."""

    def __init__(self, algo) -> None:
        self.algo = algo

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.algo.act(obs, explore=False)


def learn(algo: str, tmp_path, steps: int = 10_000) -> tuple[dict, dict]:
    """(random policy's, trained greedy policy's) mean metrics on 8 fixed evaluation worlds."""
    run = run_config_from_dict(algo, tiny_config(algo, steps))
    torch.set_num_threads(1)  # the machine may be shared; one thread is the fastest then
    seed = run.train.eval_seed
    random = evaluate(RandomPolicy(seed=0), run.world, 8, seed).summary()
    trainer = Trainer(run, seed=0, out=tmp_path / "run", progress=False)
    try:
        trainer.train()
    finally:
        trainer.close()
    after = evaluate(Greedy(trainer.algo), run.world, 8, seed).summary()
    return {k: v["mean"] for k, v in random.items()}, {k: v["mean"] for k, v in after.items()}


def assert_beats_random(random: dict, after: dict) -> None:
    """The learning tests' bar (as IMAHAC's): +100 return over random, a quarter of its crashes."""
    assert random["return_sum"] < -100, random  # random flies into the walls (-10 each)
    assert after["return_sum"] > random["return_sum"] + 100, (random, after)
    crashes = after["boundary_collisions"] + after["building_collisions"]
    assert crashes < random["boundary_collisions"] / 4, (random, after)
