"""IMAHAC learns: on a tiny world its greedy return rises clearly above the random policy's."""

import pytest
import torch
import yaml

from uavlds.evaluation import RandomPolicy, evaluate
from uavlds.learn.common.config import run_config_from_dict
from uavlds.learn.common.trainer import Trainer


@pytest.mark.slow
def test_imahac_beats_random_on_a_tiny_world(tmp_path):
    with open("configs/quick.yaml") as f:
        data = yaml.safe_load(f)
    data["train"].update(total_steps=10_000, eval_every=0, checkpoint_every=0, eval_episodes=8)
    run = run_config_from_dict("imahac", data)
    torch.set_num_threads(1)  # the machine may be shared; one thread is the fastest then
    random = evaluate(RandomPolicy(seed=0), run.world, 8, run.train.eval_seed).summary()
    random = {k: v["mean"] for k, v in random.items()}
    trainer = Trainer(run, seed=0, out=tmp_path / "run", progress=False)
    before = trainer.evaluate()
    after = trainer.train()
    trainer.close()
    # random: about -176 (it flies into the walls, -10 each); staying still scores 0
    assert random["return_sum"] < -100
    assert after["return_sum"] > random["return_sum"] + 100, (random, before, after)
    assert after["boundary_collisions"] + after["building_collisions"] < random["boundary_collisions"] / 4
