"""Checkpoints: round trip, the loaders other parts use, and resume after SIGKILL."""

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from uavlds.config import WorldConfig
from uavlds.evaluation import evaluate
from uavlds.layout import ObservationLayout
from uavlds.learn.checkpoint import (
    CheckpointError,
    load_actor,
    load_checkpoint,
    load_policy,
    write_untrained_checkpoint,
)
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.trainer import Trainer
from uavlds.learn.plot import plot_runs

PY = sys.executable


def test_load_actor_and_policy_of_an_untrained_checkpoint(tmp_path):
    world = WorldConfig(n_uavs=3, max_big=2)
    path = write_untrained_checkpoint(tmp_path / "run", "imahac", world, seed=4)
    actor, meta = load_actor(tmp_path / "run")
    assert meta["algo"] == "imahac" and meta["seed"] == 4 and meta["steps"] == 0
    assert meta["world"]["n_uavs"] == 3 and meta["layout_hash"] == ObservationLayout(3).hash
    assert isinstance(meta["code_revision"], str) and meta["code_revision"]
    obs = torch.randn(6, 3, ObservationLayout(3).size)
    logits = actor(obs)
    assert logits.shape == (6, 3, 7)
    for i in range(3):
        torch.testing.assert_close(actor.agent(i)(obs[:, i]), logits[:, i])
    policy = load_policy(path)
    actions = policy.act(obs.numpy())
    assert actions.dtype == np.int64 and actions.shape == (6, 3)
    np.testing.assert_array_equal(actions, logits.argmax(-1).numpy())
    with pytest.raises(CheckpointError, match="does not fit"):
        policy.act(np.zeros((2, 5, 84), np.float32))


def test_a_checkpoint_from_before_world_rules_existed_reads_as_uavlds_v1(tmp_path):
    """Checkpoints written before ``world.rules`` were trained on the rules now called uavlds-v1:
    eval and export must replay them on those, not on the new default."""
    path = write_untrained_checkpoint(tmp_path / "run", "maac", WorldConfig(n_uavs=2), seed=0)
    assert load_checkpoint(path)["meta"]["world"]["rules"] == "reference"
    payload = torch.load(path, weights_only=False)
    for world in (payload["meta"]["world"], payload["run_config"]["world"]):
        del world["rules"]
    torch.save(payload, path)
    loaded = load_checkpoint(path)
    assert loaded["meta"]["world"]["rules"] == loaded["run_config"]["world"]["rules"] == "uavlds-v1"


def test_sampled_policy_draws_from_the_actor_distribution_and_is_seeded(tmp_path):
    world = WorldConfig(n_uavs=2, max_big=0)
    path = write_untrained_checkpoint(tmp_path / "run", "maac", world, seed=2)
    actor, _ = load_actor(path)
    obs = np.repeat(np.random.default_rng(0).normal(size=(1, 2, ObservationLayout(2).size)), 20000, axis=0)
    obs = obs.astype(np.float32)
    probs = torch.softmax(actor(torch.from_numpy(obs[:1])), -1)[0].numpy()  # (2, 7)
    a = load_policy(path, sample_seed=7).act(obs)
    for i in range(2):
        freq = np.bincount(a[:, i], minlength=7) / len(a)
        # 20,000 draws: the standard error of each frequency is below 0.0036; allow 5 of them.
        np.testing.assert_allclose(freq, probs[i], atol=0.018)
    np.testing.assert_array_equal(load_policy(path, sample_seed=7).act(obs), a)
    assert not np.array_equal(load_policy(path, sample_seed=8).act(obs), a)


def test_missing_or_foreign_checkpoint_is_a_user_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_actor(tmp_path)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(bad)


def test_checkpoint_round_trip_restores_every_state(tiny_config, tmp_path):
    run = load_run_config(tiny_config, "imahac")
    a = Trainer(run, seed=1, out=tmp_path / "a", progress=False)
    a.train(400)
    a.close()
    b = Trainer(run, seed=1, out=tmp_path / "a", resume=True, progress=False)
    assert b.env_step == a.env_step == 400
    for name in ("obs", "next_obs", "act", "rew", "done", "trunc", "time_t"):
        np.testing.assert_array_equal(getattr(b.buffer, name), getattr(a.buffer, name))
    np.testing.assert_array_equal(b.buffer.tree.tree, a.buffer.tree.tree)
    sa, sb = a.algo.state_dict(), b.algo.state_dict()
    for net in ("actor", "critic", "target_actor", "target_critic"):
        for k in sa[net]:
            torch.testing.assert_close(sb[net][k], sa[net][k], rtol=0, atol=0)
    np.testing.assert_array_equal(b.obs, a.obs)
    b.close()


def test_a_run_checkpointed_before_a_config_field_existed_resumes(tiny_config, tmp_path):
    """Fields added to the configs later (with defaults that mean "as before") must not stop
    an older run from resuming: the stored config is read as this code reads it."""
    run = load_run_config(tiny_config, "maac")
    a = Trainer(run, seed=1, out=tmp_path / "a", progress=False)
    a.train(200)
    a.close()
    file = tmp_path / "a" / "checkpoint.pt"
    payload = torch.load(file, weights_only=False)
    del payload["run_config"]["train"]["init_from"]  # as a checkpoint of an older version
    del payload["run_config"]["world"]["rewards"]["travel_target"]
    torch.save(payload, file)
    b = Trainer(run, seed=1, out=tmp_path / "a", resume=True, progress=False)
    assert b.env_step == 200
    b.close()
    other = load_run_config(tiny_config, "imahac")  # a different config is still refused
    with pytest.raises(CheckpointError, match="another config"):
        Trainer(other, seed=1, out=tmp_path / "a", resume=True, progress=False)


def _nets_equal(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return all(torch.equal(sa[k], sb[k]) for k in sa)


def test_sampled_evaluations_are_eval_sample_of_the_checkpoint_and_leave_training_alone(
    tiny_config, tmp_path
):
    """train.eval_sampled: each evaluation also runs the policies drawing their moves, with
    the draws of ``uavlds eval --checkpoint --sample --seed eval_seed``, into eval_sampled.csv;
    switching it off changes nothing that is trained."""
    run = load_run_config(tiny_config, "maac")
    off = dataclasses.replace(run, train=dataclasses.replace(run.train, eval_sampled=False))
    trainers = {}
    for name, cfg in (("on", run), ("off", off)):
        trainers[name] = Trainer(cfg, seed=3, out=tmp_path / name, progress=False)
        trainers[name].train(400)  # one evaluation, at 400 steps, then the final checkpoint
        trainers[name].close()
    on, off_ = trainers["on"].algo, trainers["off"].algo
    for net in ("actor", "critic", "target_actor", "target_critic"):
        assert _nets_equal(getattr(on, net), getattr(off_, net)), net
    assert _rows(tmp_path / "on" / "eval.csv") == _rows(tmp_path / "off" / "eval.csv")
    assert not (tmp_path / "off" / "eval_sampled.csv").exists()
    [row] = _rows(tmp_path / "on" / "eval_sampled.csv")
    [greedy] = _rows(tmp_path / "on" / "eval.csv")
    t = run.train
    policy = load_policy(tmp_path / "on", sample_seed=t.eval_seed)
    summary = evaluate(policy, run.world, t.eval_episodes, t.eval_seed).summary()
    assert int(row["env_step"]) == 400
    for key in ("return_sum", "score", "uav_collisions", "episode_steps"):
        assert float(row[key]) == pytest.approx(summary[key]["mean"], rel=1e-5), key
    assert row["return_sum"] != greedy["return_sum"]  # it samples: the greedy moves differ
    png = tmp_path / "sampled.png"
    plot_runs([str(tmp_path / "on")], str(png), ["score"], source="eval_sampled")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_warm_start_copies_the_networks_only_and_resume_keeps_its_own(tiny_config, tmp_path):
    import dataclasses

    run = load_run_config(tiny_config, "imahac")
    src = Trainer(run, seed=1, out=tmp_path / "src", progress=False)
    src.train(400)
    src.close()
    # A curriculum step: another world (bigger map, more boxes), same UAVs and networks.
    world = dataclasses.replace(run.world, map_size=9, max_small=3)
    train = dataclasses.replace(run.train, init_from=str(tmp_path / "src"))
    warm_run = dataclasses.replace(run, world=world, train=train)
    warm = Trainer(warm_run, seed=2, out=tmp_path / "warm", progress=False)
    for net in ("actor", "critic", "target_actor", "target_critic"):
        assert _nets_equal(getattr(warm.algo, net), getattr(src.algo, net)), net
    assert warm.algo.updates == 0 and not warm.algo.critic_opt.state and len(warm.buffer) == 0
    warm.train(200)
    warm.close()
    assert not _nets_equal(warm.algo.actor, src.algo.actor)  # it trained on from there
    resumed = Trainer(warm_run, seed=2, out=tmp_path / "warm", resume=True, progress=False)
    assert _nets_equal(resumed.algo.actor, warm.algo.actor)  # not copied again over its own
    resumed.close()


@pytest.mark.parametrize(
    ("algo", "override", "message"),
    [
        ("maac", {}, "trained with imahac"),
        ("imahac", {"world": {"n_uavs": 3}}, "same world.n_uavs"),
        ("imahac", {"algo": {"fusion_actor": False}}, "does not fit"),
    ],
)
def test_warm_start_from_a_mismatched_checkpoint_is_a_user_error(tmp_path, algo, override, message):
    from uavlds.learn.common.config import run_config_from_dict

    src = write_untrained_checkpoint(tmp_path / "src", "imahac", WorldConfig(n_uavs=2, max_big=0))
    data = {"train": {"init_from": str(src)}, "world": {"n_uavs": 2, "max_big": 0}}
    for section, values in override.items():
        data[section] = {**data.get(section, {}), **values}
    with pytest.raises(CheckpointError, match=message):
        Trainer(run_config_from_dict(algo, data), seed=0, out=tmp_path / "run", progress=False)


def test_best_pt_holds_the_networks_of_the_best_sampled_evaluation(tiny_config, tmp_path, capsys):
    """train.keep_best: best.pt is the run's networks at its best sampled evaluation (the
    first of equal ones), evaluates to that evaluation's numbers, and says which worlds chose
    it, so that ``uavlds eval`` on those worlds warns that its Score there is optimistic.
    (This run's Scores are all 0 and its returns differ: the first evaluation is the best,
    not the last nor the one of the highest return.)"""
    from uavlds.cli import main

    run = load_run_config(tiny_config, "maac")
    run = dataclasses.replace(run, train=dataclasses.replace(run.train, eval_every=200))
    t = run.train
    trainer = Trainer(run, seed=5, out=tmp_path / "a", progress=False)
    trainer.train(1200)
    trainer.close()
    rows = _rows(tmp_path / "a" / "eval_sampled.csv")
    assert len(rows) == 6
    scores = [float(r["score"]) for r in rows]
    row = rows[scores.index(max(scores))]
    best = load_checkpoint(tmp_path / "a" / "best.pt")
    assert "trainer" not in best and best["meta"]["steps"] == int(row["env_step"]) < 1200
    assert best["meta"]["chosen_on"] == {
        "score": max(scores),
        "sampled": True,
        "eval_seed": t.eval_seed,
        "episodes": t.eval_episodes,
    }
    policy = load_policy(tmp_path / "a" / "best.pt", sample_seed=t.eval_seed)
    summary = evaluate(policy, run.world, t.eval_episodes, t.eval_seed).summary()
    assert summary["return_sum"]["mean"] == pytest.approx(float(row["return_sum"]), rel=1e-5)
    assert summary["return_sum"]["mean"] != pytest.approx(float(rows[-1]["return_sum"]), rel=1e-5)

    argv = ["eval", "--checkpoint", str(tmp_path / "a" / "best.pt"), "--episodes", "1", "--json"]
    assert main([*argv, "--seed", str(t.eval_seed), "--sample"]) == 0
    out, err = capsys.readouterr()
    assert "optimistic" in err and "checkpoint:a/best.pt (sampled)" in out
    assert main([*argv, "--seed", "7"]) == 0
    assert "optimistic" not in capsys.readouterr().err

    off = dataclasses.replace(run, train=dataclasses.replace(t, keep_best=False))
    trainer = Trainer(off, seed=5, out=tmp_path / "off", progress=False)
    trainer.train(400)
    trainer.close()
    assert not (tmp_path / "off" / "best.pt").exists()


def _train_cmd(config, out, steps, resume=False):
    cmd = [PY, "-m", "uavlds.cli", "train", "--algo", "imahac", "--config", str(config), "--seed", "3"]
    cmd += ["--steps", str(steps), "--out", str(out), "--threads", "1", "--no-progress"]
    return cmd + (["--resume"] if resume else [])


def _rows(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return [
        {k: v for k, v in r.items() if k not in ("collect_s", "update_s", "wall_s", "wall_s_per_episode")}
        for r in rows
    ]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_resume_after_sigkill_equals_an_uninterrupted_run(tiny_config, tmp_path, sig):
    """SIGKILL: the run resumes from its last checkpoint. SIGINT (Ctrl-C): it first saves a
    checkpoint of the step it was in and exits cleanly. Either way the resumed run equals an
    uninterrupted one."""
    steps = 1200
    full, killed = tmp_path / "full", tmp_path / "killed"
    subprocess.run(_train_cmd(tiny_config, full, steps), check=True, capture_output=True, timeout=240)
    proc = subprocess.Popen(
        _train_cmd(tiny_config, killed, steps), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            ckpt = killed / "checkpoint.pt"
            if ckpt.exists() and load_checkpoint(ckpt)["meta"]["steps"] >= 400:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    killed_at = load_checkpoint(killed)["meta"]["steps"]
    assert 400 <= killed_at < steps
    if sig == signal.SIGINT:
        assert proc.returncode == 0 and b"stopping after this step" in proc.stderr.read()
        last_row = int((killed / "train.csv").read_text().splitlines()[-1].split(",")[0])
        assert killed_at >= last_row  # the checkpoint holds every episode logged
    subprocess.run(
        _train_cmd(tiny_config, killed, steps, resume=True), check=True, capture_output=True, timeout=240
    )
    a, b = load_checkpoint(full), load_checkpoint(killed)
    assert a["meta"]["steps"] == b["meta"]["steps"] == steps
    for net, tensors in a["algo_state"].items():
        if isinstance(tensors, dict) and net in ("actor", "critic", "target_actor", "target_critic"):
            for k, v in tensors.items():
                assert torch.equal(v, b["algo_state"][net][k]), f"{net}.{k} differs after resume"
    assert _rows(full / "train.csv") == _rows(killed / "train.csv")
    assert _rows(full / "eval.csv") == _rows(killed / "eval.csv")
    assert _rows(full / "eval_sampled.csv") == _rows(killed / "eval_sampled.csv")
    best_a, best_b = load_checkpoint(full / "best.pt"), load_checkpoint(killed / "best.pt")
    assert best_a["meta"]["chosen_on"] == best_b["meta"]["chosen_on"]
    for k, v in best_a["algo_state"]["actor"].items():
        assert torch.equal(v, best_b["algo_state"]["actor"][k]), f"best.pt's actor.{k} differs after resume"


def test_a_second_trainer_in_the_same_run_directory_is_refused(tiny_config, tmp_path):
    """Two trainers in one directory would interleave CSV rows and overwrite checkpoints."""
    run = load_run_config(tiny_config, "maac")
    first = Trainer(run, seed=0, out=tmp_path / "a", progress=False)
    code = (
        "import sys; from uavlds.learn.common.config import load_run_config;"
        "from uavlds.learn.common.trainer import Trainer;"
        f"Trainer(load_run_config({str(tiny_config)!r}, 'maac'), 0, {str(tmp_path / 'a')!r}, resume=True)"
    )
    other = subprocess.run([PY, "-c", code], capture_output=True, text=True)
    assert other.returncode != 0 and f"another process (pid {os.getpid()})" in other.stderr
    first.close()
    Trainer(run, seed=0, out=tmp_path / "a", resume=True, progress=False).close()  # free again
    # a run that cannot start leaves no directory behind
    bad = dataclasses.replace(run, train=dataclasses.replace(run.train, init_from=str(tmp_path / "none")))
    with pytest.raises(CheckpointError, match="init_from"):
        Trainer(bad, seed=0, out=tmp_path / "b", progress=False)
    assert not (tmp_path / "b").exists()
