"""``uavlds plot``: groups runs by configuration, names what tells groups apart, writes a PNG."""

import dataclasses
import logging
import shutil

import numpy as np
import pytest
import yaml

from uavlds.cli import UserError
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.trainer import Trainer
from uavlds.learn.plot import _distinguish, _read_run, plot_runs, read_losses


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
    names = plot_runs(dirs, str(out), ["score", "return_sum"], source="train")
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    box_label, hub_label = sorted(names)
    assert box_label.endswith("(world.rewards.travel_target=box) (1 seed)")
    assert hub_label.endswith("(world.rewards.travel_target=hub) (2 seeds)")
    assert plot_runs(dirs, str(out), ["score"], source="train", per_run=True) == [
        "hub_s0",
        "hub_s1",
        "box_s0",
    ]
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


def test_a_run_saved_before_a_config_field_existed_groups_with_later_seeds(tiny_config, tmp_path):
    """config.yaml of an older run lacks fields added since (with defaults meaning "as
    before"): it is read as this code reads it, so its curve joins the later seeds'."""
    run = load_run_config(tiny_config, "maac")
    for seed in (0, 1):
        t = Trainer(run, seed=seed, out=tmp_path / f"s{seed}", progress=False)
        t.train(120)
        t.close()
    old = tmp_path / "s1" / "config.yaml"
    saved = yaml.safe_load(old.read_text())
    del saved["train"]["eval_sampled"]
    old.write_text(yaml.safe_dump(saved))
    (a, _), (b, _) = (_read_run(tmp_path / f"s{seed}", "train") for seed in (0, 1))
    sections = ("algo_name", "algo", "world", "train")
    assert {k: a[k] for k in sections} == {k: b[k] for k in sections}
    assert b["train"]["eval_sampled"] is True


def test_losses_source_reads_the_runs_tensorboard_or_a_copied_losses_csv(tiny_config, tmp_path):
    run = load_run_config(tiny_config, "maac")
    t = Trainer(run, seed=0, out=tmp_path / "s0", progress=False)
    t.train(240)
    last = dict(t.losses)
    t.close()
    losses = read_losses(tmp_path / "s0")
    assert {"env_step", "entropy", "q_mean", "q_loss"} <= set(losses)
    # one row per update round that updated, in step order, the last one the trainer's last
    assert np.all(np.diff(losses["env_step"]) > 0) and len(losses["env_step"]) > 3
    for name in ("entropy", "q_mean", "q_loss"):
        assert losses[name][-1] == pytest.approx(last[name], rel=1e-6)
    out = tmp_path / "losses.png"
    plot_runs([str(tmp_path / "s0")], str(out), ["entropy", "q_mean"], source="losses")
    assert out.read_bytes()[:4] == b"\x89PNG"
    # a results/ copy: config.yaml and losses.csv, no tb/
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(tmp_path / "s0" / "config.yaml", copy)
    with open(copy / "losses.csv", "w") as f:
        f.write(
            "env_step,entropy\n"
            + "".join(f"{s},{e}\n" for s, e in zip(losses["env_step"], losses["entropy"]))
        )
    _, cols = _read_run(copy, "losses")
    np.testing.assert_allclose(cols["entropy"], losses["entropy"])
    with pytest.raises(UserError, match="needs config.yaml and tb/ or losses.csv"):
        _read_run(tmp_path, "losses")


def test_a_resumed_runs_purged_overlap_reads_quietly(tmp_path, caplog):
    """A resume purges TensorBoard's events past its checkpoint (SummaryWriter purge_step):
    read_losses keeps the resumed values and does not pass on TensorBoard's "out of order"
    warning, which is expected there, not news."""
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "run"
    for purge, steps, value in [(None, range(1, 6), 1.0), (3, range(3, 7), 2.0)]:
        with SummaryWriter(str(run / "tb"), purge_step=purge) as w:
            for step in steps:
                w.add_scalar("losses/q_loss", value, step)
    with caplog.at_level(logging.WARNING):
        losses = read_losses(run)
    assert list(losses["env_step"]) == [1, 2, 3, 4, 5, 6]
    assert list(losses["q_loss"]) == [1.0, 1.0, 2.0, 2.0, 2.0, 2.0]
    assert not [r for r in caplog.records if "out of order" in r.getMessage()]

    # the same files named as a process's 9th and 10th writers in one second (as in CI): read
    # in the order written, not as the names sort as text
    first, second = sorted((run / "tb").iterdir(), key=lambda p: p.stat().st_mtime_ns)
    first.rename(run / "tb" / "events.out.tfevents.1797812287.vm.16320.9")
    second.rename(run / "tb" / "events.out.tfevents.1797812287.vm.16320.10")
    assert list(read_losses(run)["q_loss"]) == [1.0, 1.0, 2.0, 2.0, 2.0, 2.0]
