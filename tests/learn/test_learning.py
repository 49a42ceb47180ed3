"""IMAHAC learns: on a tiny world its greedy return rises clearly above the random policy's."""

import numpy as np
import pytest
import torch
import yaml
from baseline_helpers import LEARNING_WORLD

from uavlds.evaluation import RandomPolicy, evaluate
from uavlds.learn.common.config import run_config_from_dict
from uavlds.learn.common.trainer import Trainer, _Greedy


@pytest.mark.slow
@pytest.mark.timeout(900)  # about 1 minute on an idle 2-core machine, several when it is shared
def test_imahac_beats_random_on_a_tiny_world(tmp_path):
    """The learning tests' world (2 UAVs, small boxes only), 64-wide networks, 10k env steps.

    Random flies into the walls (-10 each) for a return near -180; staying still scores 0.
    A greedy policy trained this briefly is good in most worlds but may still push against a
    wall forever in one (-10 per step), so the test compares medians over 8 fixed worlds.
    """
    data = yaml.safe_load(LEARNING_WORLD.read_text())  # uavlds-v1: walls cost -10, as the bar below
    data["train"].update(total_steps=10_000, eval_every=0, checkpoint_every=0, eval_episodes=0)
    data["algo"].update(critic_hidden=64, pol_hidden=64, sensor_hidden=32, batch_size=128)
    run = run_config_from_dict("imahac", data)
    torch.set_num_threads(1)  # the machine may be shared; one thread is the fastest then
    seed = run.train.eval_seed
    random = evaluate(RandomPolicy(seed=0), run.world, 8, seed).episodes
    trainer = Trainer(run, seed=0, out=tmp_path / "run", progress=False)
    trainer.train()
    trainer.close()
    trained = evaluate(_Greedy(trainer.algo), run.world, 8, seed).episodes
    assert np.median(random["return_sum"]) < -100
    assert np.median(trained["return_sum"]) > np.median(random["return_sum"]) + 100, (random, trained)
    collisions = trained["boundary_collisions"] + trained["building_collisions"]
    assert np.median(collisions) < np.median(random["boundary_collisions"]) / 4
