"""``uavlds plot``: groups runs by configuration, names what tells groups apart, writes a PNG."""

import dataclasses

import pytest

from uavlds.cli import UserError
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.trainer import Trainer
from uavlds.learn.plot import _distinguish, plot_runs


def test_runs_that_differ_in_the_world_are_two_labelled_groups(tiny_config, tmp_path):
    run = load_run_config(tiny_config, "maac")
    box = dataclasses.replace(
        run,
        world=dataclasses.replace(
            run.world, rewards=dataclasses.replace(run.world.rewards, travel_target="box")
        ),
    )
    dirs = []
    for name, cfg, seed in (("hub_s0", run, 0), ("hub_s1", run, 1), ("box_s0", box, 0)):
        t = Trainer(cfg, seed=seed, out=tmp_path / name, progress=False)
        t.train(240)
        t.close()
        dirs.append(str(tmp_path / name))
    out = tmp_path / "curves.png"
    plot_runs(dirs, str(out), ["score", "return_sum"], source="train")
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(UserError, match="nope: no such column"):
        plot_runs(dirs, str(out), ["nope"], source="train")


def test_labels_name_the_settings_in_which_same_algorithm_groups_differ():
    configs = {
        "a": {"world": {"map_size": 9, "rewards": {"travel_target": "hub"}}, "train": {"n_envs": 4}},
        "b": {"world": {"map_size": 9, "rewards": {"travel_target": "box"}}, "train": {"n_envs": 4}},
        "c": {"world": {"map_size": 13, "rewards": {"travel_target": "hub"}}, "train": {"n_envs": 4}},
    }
    labels = _distinguish({"a": "maac", "b": "maac", "c": "imahac"}, configs)
    assert labels == {
        "a": "maac (world.rewards.travel_target=hub)",
        "b": "maac (world.rewards.travel_target=box)",
        "c": "imahac",
    }
