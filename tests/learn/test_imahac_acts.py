"""The readings under which IMAHAC's contributions act, and the quantities that show it:
each against a direct numpy computation or an exact identity."""

import dataclasses

import numpy as np
import pytest
import torch
import yaml

from uavlds.layout import ObservationLayout
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.replay import PrioritySpec, ReplayBuffer
from uavlds.learn.common.sumtree import SumTree
from uavlds.learn.imahac import IMAHAC_SWITCHES, DissimilarityLayer, head_cosine_mean
from uavlds.learn.maac import MAAC, AttentionCritic, MAACConfig

from .conftest import TINY


def _push(buf, n, rng):
    buf.push(
        rng.normal(size=(n, 2, 3)).astype(np.float32),
        rng.integers(0, 7, (n, 2)),
        rng.normal(size=(n, 2)).astype(np.float32),
        rng.normal(size=(n, 2, 3)).astype(np.float32),
        np.zeros(n, bool),
        np.zeros(n, bool),
    )


# ----------------------------------------------------------------------------- dissimilarity


def test_active_fraction_is_the_share_of_pairs_with_a_negative_cosine():
    rng = np.random.default_rng(0)
    n, b, h = 4, 50, 6
    x = rng.normal(size=(n, b, h))
    x[:, ::3] = np.abs(x[:, ::3])  # every third sample: no pair points apart
    layer = DissimilarityLayer(n, h, 3)
    layer(torch.tensor(x, dtype=torch.float32))
    unit = x / np.linalg.norm(x, axis=-1, keepdims=True)
    cos = np.einsum("ibh,jbh->bij", unit, unit)
    off = ~np.eye(n, dtype=bool)
    expected = (cos[:, off] < 0).mean()
    assert 0.1 < expected < 0.9
    assert layer.active_fraction() == pytest.approx(expected, abs=1e-12)
    layer(torch.tensor(np.abs(x), dtype=torch.float32))
    assert layer.active_fraction() == 0.0


def test_in_a_trained_critic_pre_activation_pairs_are_active_and_post_activation_ones_are_not(tmp_path):
    """Two short IMAHAC trainings on the tiny world, alike but for dissim_cos_of: from the
    losses.csv the trainer writes, about half the pairs have a weight before the encoder's
    LeakyReLU and none after it, at the end of training as at its start."""
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.common.nets import one_thread
    from uavlds.learn.common.trainer import Trainer

    last = {}
    for cos_of in ("embedding", "pre_activation"):
        data = {**TINY, "algo": {**TINY["algo"], "dissim_cos_of": cos_of}}
        data["train"] = {**TINY["train"], "total_steps": 600, "eval_every": 0, "eval_episodes": 0}
        trainer = Trainer(run_config_from_dict("imahac", data), seed=0, out=tmp_path / cos_of, progress=False)
        with one_thread():  # 4x faster on a loaded machine
            trainer.train()
        trainer.close()
        rows = np.genfromtxt(tmp_path / cos_of / "losses.csv", delimiter=",", names=True)
        assert len(rows) >= 5
        last[cos_of] = rows["dissim_active_fraction"]
        for name in ("tt_per_factor_min", "tt_per_factor_median", "tt_per_factor_max", "head_dissim"):
            assert np.isfinite(rows[name]).all()
        assert (rows["tt_per_factor_min"] <= rows["tt_per_factor_median"]).all()
        assert (rows["tt_per_factor_median"] <= rows["tt_per_factor_max"]).all()
    assert (last["embedding"] < 0.01).all()
    assert (last["pre_activation"] > 0.2).all()


def test_losses_csv_of_a_resumed_run_equals_an_uninterrupted_one(tmp_path):
    """Rows written after the checkpoint are cut on resume, and the run goes on to the same
    rows as one never stopped (TT-PER with the age reading, whose error terms the checkpoint
    must carry)."""
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.common.nets import one_thread
    from uavlds.learn.common.trainer import Trainer

    data = {**TINY, "algo": {**TINY["algo"], "tt_per_time": "age", "dissim_cos_of": "pre_activation"}}
    data["train"] = {**TINY["train"], "total_steps": 400, "eval_every": 0, "eval_episodes": 0}
    run = run_config_from_dict("imahac", data)
    with one_thread():
        whole = Trainer(run, seed=3, out=tmp_path / "whole", progress=False)
        whole.train()
        whole.close()
        part = Trainer(run, seed=3, out=tmp_path / "part", progress=False)
        part.train(200)
        part.close()
        with open(tmp_path / "part" / "losses.csv", "a") as f:
            f.write("999,not,a,row\n")  # as if written after the checkpoint, then killed
        part = Trainer(run, seed=3, out=tmp_path / "part", resume=True, progress=False)
        part.train()
        part.close()
    expected = (tmp_path / "whole" / "losses.csv").read_text()
    assert expected.count("\n") >= 4
    assert (tmp_path / "part" / "losses.csv").read_text() == expected


# ----------------------------------------------------------------------------- head term


def test_head_cosine_mean_against_numpy():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 7, 4, 5))
    x[0, 0, 2] = 0.0  # a zero head: cosine 0 with the others
    got = float(head_cosine_mean(torch.tensor(x)))
    cosines = []
    for a in range(3):
        for b in range(7):
            for h in range(4):
                for k in range(h + 1, 4):
                    u, v = x[a, b, h], x[a, b, k]
                    denom = max(np.linalg.norm(u), 1e-8) * max(np.linalg.norm(v), 1e-8)
                    cosines.append(u @ v / denom)
    assert got == pytest.approx(np.mean(cosines), abs=1e-6)


def _batch(n, d, b, seed):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(b, n, d)
    buf.push(
        rng.normal(size=(b, n, d)).astype(np.float32),
        rng.integers(0, 7, (b, n)),
        rng.normal(size=(b, n)).astype(np.float32),
        rng.normal(size=(b, n, d)).astype(np.float32),
        np.zeros(b, bool),
        np.zeros(b, bool),
    )
    return buf.sample(b, rng)


def test_head_dissim_reg_adds_its_weighted_cosine_to_the_critic_loss():
    """Same seed, same batch: the first step's q_loss differs by exactly reg · mean cos of
    the logged head_dissim (= 1 - mean cos), and the regulariser's gradient reaches the
    attention's projections."""
    n, d = 3, ObservationLayout(3).size
    batch = _batch(n, d, 64, seed=2)
    base = dict(IMAHAC_SWITCHES, critic_hidden=32, attend_heads=4, batch_size=64, precision="fp32")
    logs = {}
    for reg in (0.0, 0.5):
        algo = MAAC(MAACConfig(**base, head_dissim_reg=reg), n, d, 7, seed=0)
        logs[reg], _ = algo.update_step(batch)
    assert logs[0.0]["head_dissim"] == logs[0.5]["head_dissim"]
    assert logs[0.5]["q_loss"] - logs[0.0]["q_loss"] == pytest.approx(
        0.5 * (1.0 - logs[0.0]["head_dissim"]), rel=1e-4
    )
    critic = AttentionCritic(n, d, 7, MAACConfig(**base, head_dissim_reg=0.5))
    obs = torch.randn(n, 16, d)
    critic(obs, torch.nn.functional.one_hot(torch.randint(0, 7, (n, 16)), 7).float())
    head_cosine_mean(critic.heads_out).backward()
    assert critic.value.weight.grad.abs().sum() > 0 and critic.key.weight.grad.abs().sum() > 0


# ----------------------------------------------------------------------------- shared encoder


def test_shared_state_encoder_is_one_encoder_applied_to_every_agent():
    """One (1, D, H) encoder; the critic equals a per-agent critic whose N encoders are copies
    of it, and every agent's loss reaches it, so its gradient is scaled 1/N."""
    n, d = 3, ObservationLayout(3).size
    cfg = MAACConfig(dissimilarity=True, critic_hidden=32, attend_heads=2, precision="fp32")
    shared = AttentionCritic(n, d, 7, dataclasses.replace(cfg, shared_state_encoder=True))
    per_agent = AttentionCritic(n, d, 7, cfg)
    assert tuple(shared.s_enc.weight.shape) == (1, d, 32)
    state = shared.state_dict()
    state["s_enc.weight"] = state["s_enc.weight"].expand(n, -1, -1).clone()
    state["s_enc.bias"] = state["s_enc.bias"].expand(n, -1, -1).clone()
    per_agent.load_state_dict(state)
    obs = torch.randn(n, 20, d)
    act = torch.nn.functional.one_hot(torch.randint(0, 7, (n, 20)), 7).float()
    torch.testing.assert_close(shared(obs, act)[0], per_agent(obs, act)[0])
    assert {id(p) for p in shared.s_enc.parameters()} <= {id(p) for p in shared.shared}


# ----------------------------------------------------------------------------- TT-PER time


def _age_factors(buf, spec):
    """The age reading's factors of slots 0..n-1, written out: slot s holds push number p with
    p = s mod capacity among the last n pushes; age = pushed - p."""
    n = len(buf)
    pushes = np.arange(buf.pushed - n, buf.pushed)
    age = np.empty(n)
    age[pushes % buf.capacity] = buf.pushed - pushes
    return 1.0 - np.exp(-spec.k * spec.time_scale * (1.0 - (age - 1) / n))


@pytest.mark.parametrize("pushed", [7, 20, 33])  # not full, full, wrapped
def test_age_reading_factors_and_leaves_against_the_formula(pushed):
    rng = np.random.default_rng(3)
    spec = PrioritySpec(time="age", time_scale=2.0)
    buf = ReplayBuffer(20, 2, 3, spec)
    _push(buf, pushed, rng)
    buf.sample(1, rng)  # the tree takes in the new slots (and the ages) lazily
    n = len(buf)
    err = rng.random(n) * 3
    buf.update_priorities(np.arange(n), err)
    f = _age_factors(buf, spec)
    np.testing.assert_allclose(buf.time_factors(np.arange(n)), f, rtol=1e-12)
    np.testing.assert_allclose(buf.tree.leaves[:n], (err * f + spec.eps) ** spec.sigma, rtol=1e-12)
    _push(buf, 3, rng)  # everything ages: the leaves follow without a refresh
    buf.sample(1, rng)
    n = len(buf)
    f = _age_factors(buf, spec)
    np.testing.assert_allclose(buf.tree.leaves[:n], (buf.err[:n] * f + spec.eps) ** spec.sigma, rtol=1e-12)
    np.testing.assert_allclose(buf.tree.total, buf.tree.leaves.sum(), rtol=1e-12)


@pytest.mark.parametrize("time", ["stored", "age"])
def test_time_factor_spread_is_min_lower_median_max_over_the_buffer(time):
    rng = np.random.default_rng(4)
    buf = ReplayBuffer(50, 2, 3, PrioritySpec(time=time, time_unit_steps=4))
    for pushed in (9, 50, 77):
        _push(buf, pushed - buf.pushed, rng)
        n = len(buf)
        if time == "age":
            f = np.sort(_age_factors(buf, buf.priority))
        else:
            f = np.sort(1.0 - np.exp(-0.95 * buf.time_t[:n].astype(np.float64)))
        np.testing.assert_allclose(buf.time_factor_spread(), (f[0], f[(n - 1) // 2], f[-1]), rtol=1e-6)


def test_age_reading_samples_recent_slots_more_often_than_old_ones_throughout_a_run():
    """Equal errors everywhere: the oldest quarter of the buffer is drawn far less often than
    the newest quarter, after the buffer wrapped as before; with the stored reading and the
    default unit both quarters are drawn alike once the run is a few thousand steps old."""
    rng = np.random.default_rng(5)
    for time, low, high in (("age", 0.0, 0.45), ("stored", 0.95, 1.05)):
        buf = ReplayBuffer(4000, 2, 3, PrioritySpec(time=time))
        for _ in range(3):
            _push(buf, 4000, rng)
            buf.sample(1, rng)
            n = len(buf)
            buf.update_priorities(np.arange(n), np.ones(n))
            age = (buf.pushed - 1 - np.arange(n)) % buf.capacity + 1
            draws = age[buf.sample(20_000, rng).index]
            ratio = np.mean(draws > 3 * n // 4) / np.mean(draws <= n // 4)
            assert low < ratio < high, (time, ratio)


def test_age_reading_state_round_trips():
    rng = np.random.default_rng(6)
    a = ReplayBuffer(30, 2, 3, PrioritySpec(time="age"))
    _push(a, 40, rng)
    a.update_priorities(np.arange(30), rng.random(30))
    b = ReplayBuffer(30, 2, 3, PrioritySpec(time="age"))
    b.write_rows(10, a.rows(10, 40))
    b.load_small_state(a.small_state())
    _push(a, 5, rng)
    _push(b, 5, np.random.default_rng(0))
    x, y = a.sample(64, np.random.default_rng(1)), b.sample(64, np.random.default_rng(1))
    np.testing.assert_array_equal(x.index, y.index)
    np.testing.assert_array_equal(a.tree.tree, b.tree.tree)


def test_sumtree_rebuild_equals_updates():
    rng = np.random.default_rng(7)
    values = rng.random(13)
    by_update, rebuilt = SumTree(13), SumTree(13)
    by_update.update(np.arange(13), values)
    rebuilt.update(np.arange(13), rng.random(13))
    rebuilt.rebuild(values)
    np.testing.assert_allclose(rebuilt.tree, by_update.tree, rtol=1e-12)


# ----------------------------------------------------------------------------- bench, config


def test_bench_reports_what_acted_on_its_batches():
    from uavlds.learn.bench import _fill, acting, bench_updates
    from uavlds.learn.common.nets import one_thread

    rng = np.random.default_rng(8)
    factors = [rng.random(5), rng.random(4)]
    got = acting([0.25, None, 0.75], factors)
    f = np.concatenate(factors)
    assert got == {
        "dissim_active_fraction": 0.5,
        "tt_per_time_factor": {"min": f.min(), "median": np.median(f), "max": f.max()},
    }
    assert acting([None], []) == {"dissim_active_fraction": None, "tt_per_time_factor": None}
    n, d = 3, ObservationLayout(3).size
    cfg = MAACConfig(**IMAHAC_SWITCHES, dissim_cos_of="pre_activation", tt_per_time="age", batch_size=32)
    algo = MAAC(dataclasses.replace(cfg, critic_hidden=32, attend_heads=2), n, d, 7, seed=0)
    buf = algo.make_buffer(1000, n, d)
    _fill(buf, 1000, rng)
    with one_thread():
        acted = bench_updates(algo, buf, rounds=2)
    assert 0.2 < acted["dissim_active_fraction"] < 0.8
    spread = acted["tt_per_time_factor"]
    assert 0.0 <= spread["min"] <= spread["median"] <= spread["max"] <= 1 - np.exp(-0.95) + 1e-12


def test_imahac_paper_config_is_paper_yaml_with_the_readings_that_act():
    imahac = load_run_config("configs/imahac-paper.yaml", "imahac")
    paper = load_run_config("configs/paper.yaml", "imahac")
    assert imahac.world == paper.world and imahac.train == paper.train
    assert imahac.algo_cfg == dataclasses.replace(
        paper.algo_cfg,
        dissim_cos_of="pre_activation",
        head_dissim_reg=0.01,
        tt_per_time="age",
        tt_per_time_scale=1.0,
        shared_state_encoder=True,
    )
    # MAAC from the same file is MAAC on paper.yaml: the same world and budget
    assert load_run_config("configs/imahac-paper.yaml", "maac") == load_run_config(
        "configs/paper.yaml", "maac"
    )


def test_the_new_readings_are_off_by_default_in_every_shipped_config():
    for name in ("paper", "paper-tuned", "imahac-tuned", "quick"):
        cfg = load_run_config(f"configs/{name}.yaml", "imahac").algo_cfg
        assert (cfg.dissim_cos_of, cfg.head_dissim_reg, cfg.tt_per_time, cfg.shared_state_encoder) == (
            "embedding",
            0.0,
            "stored",
            False,
        )


def test_bad_values_of_the_new_fields_name_them(tmp_path):
    from uavlds.config import ConfigError

    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"algo": {"tt_per_time": "written"}}))
    with pytest.raises(ConfigError, match="algo.tt_per_time: must be one of stored, age"):
        load_run_config(path, "imahac")
    for field, value, message in (
        ("tt_per_time_scale", 0.0, "tt_per_time_scale: must be positive"),
        ("head_dissim_reg", -1.0, "head_dissim_reg: must be >= 0"),
    ):
        with pytest.raises(ConfigError, match=message):
            MAAC(MAACConfig(**{field: value}), 2, ObservationLayout(2).size, 7, seed=0)
