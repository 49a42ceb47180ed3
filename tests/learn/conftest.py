"""A tiny training config shared by the trainer and checkpoint tests."""

import pytest
import yaml

TINY = {
    "train": {
        "total_steps": 1200,
        "n_envs": 2,
        "steps_per_update": 20,
        "buffer_size": 700,
        "eval_every": 400,
        "eval_episodes": 2,
        "checkpoint_every": 200,
    },
    "algo": {
        "batch_size": 32,
        "num_updates": 2,
        "critic_hidden": 32,
        "pol_hidden": 32,
        "attend_heads": 2,
        "sensor_hidden": 16,
        "dissim_dim": 8,
    },
    "world": {
        "rules": "uavlds-v1",  # episodes end once both boxes ship (the demo tests count on it)
        "n_uavs": 2,
        "map_size": 7,
        "n_buildings": 1,
        "max_small": 2,
        "max_big": 0,
        "episode_steps": 60,
    },
}


@pytest.fixture
def tiny_config(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path
