"""MAAC's critic, losses and update: the reference's formulas, checked by brute force."""

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from uavlds.config import ConfigError
from uavlds.layout import ObservationLayout
from uavlds.learn.common.replay import Batch
from uavlds.learn.imahac import IMAHAC_SWITCHES
from uavlds.learn.maac import (
    MAAC,
    AttentionCritic,
    MAACConfig,
    counterfactual_baseline,
    policy_loss,
    soft_q_target,
    td_loss,
)

N = 5
D = ObservationLayout(N).size


def _critic(**switches):
    torch.manual_seed(0)
    return AttentionCritic(N, D, 7, MAACConfig(**switches)).train()


def _inputs(b=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N, b, D, generator=g)
    act = torch.randint(0, 7, (N, b), generator=g)
    return obs, act


@pytest.mark.parametrize(
    "switches",
    [{}, {"dissimilarity": True, "pre_ln": True}, {"pre_ln": True, "pre_ln_at": "attention"}],
)
def test_attention_never_attends_to_self(switches):
    critic = _critic(**switches)
    obs, act = _inputs()
    onehot = F.one_hot(act, 7).float()
    _, logits = critic(obs, onehot)
    # Agent 0's own state-action encoding feeds only the others' keys and values: changing a_0
    # changes nothing in Q_0 (its Q for every action), but does change the others' Q.
    changed = onehot.clone()
    changed[0] = F.one_hot((act[0] + 1) % 7, 7).float()
    q_before, _ = critic(obs, onehot)
    q_after, _ = critic(obs, changed)
    torch.testing.assert_close(q_after[0], q_before[0])
    assert (q_after[1:] - q_before[1:]).abs().max() > 1e-4
    # The softmax puts exactly zero weight on j == i.
    scaled = (logits / np.sqrt(critic.d_k)).masked_fill(critic.self_mask[:, :, None, None], float("-inf"))
    weights = torch.softmax(scaled, dim=1)
    assert torch.all(weights[torch.arange(N), torch.arange(N)] == 0)
    torch.testing.assert_close(weights.sum(1), torch.ones(N, obs.shape[1], critic.heads))


@pytest.mark.parametrize("pre_ln_at", ["head", "attention"])
def test_pre_ln_normalises_where_it_says(pre_ln_at):
    """Scaling both encoders by c > 0 scales their (LeakyReLU) outputs by c. A LayerNorm on the
    attention's inputs makes the attention logits blind to that; one in the Q head does not."""
    critic = _critic(pre_ln=True, pre_ln_at=pre_ln_at, precision="fp32")
    assert (critic.ln is None) == (pre_ln_at == "attention")
    assert (critic.sa_ln is None) == (critic.s_ln is None) == (pre_ln_at == "head")
    obs, act = _inputs()
    onehot = F.one_hot(act, 7).float()
    _, logits = critic(obs, onehot)
    with torch.no_grad():
        for enc in (critic.sa_enc, critic.s_enc):
            enc.weight.mul_(3.0)
            enc.bias.mul_(3.0)
    _, scaled = critic(obs, onehot)
    if pre_ln_at == "attention":
        torch.testing.assert_close(scaled, logits, atol=1e-3, rtol=1e-3)
    else:
        assert not torch.allclose(scaled, logits, atol=1e-2)


def test_baseline_equals_sum_over_counterfactual_passes():
    critic = _critic(dissimilarity=True)
    obs, act = _inputs()
    probs = torch.softmax(torch.randn(N, obs.shape[1], 7), -1)
    with torch.no_grad():
        all_q, _ = critic(obs, F.one_hot(act, 7).float())
        b = counterfactual_baseline(all_q, probs)
        for i in range(N):
            brute = torch.zeros(obs.shape[1])
            for a in range(7):
                cf = act.clone()
                cf[i] = a
                q_cf, _ = critic(obs, F.one_hot(cf, 7).float())
                brute += probs[i, :, a] * q_cf[i, :, a]
            torch.testing.assert_close(b[i], brute, rtol=1e-5, atol=1e-5)


def test_soft_q_target_formula():
    rew, nq, logp = torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, 4.0]]), torch.tensor([[-1.0, -2.0]])
    done = torch.tensor([0.0, 1.0])
    y = soft_q_target(rew, nq, logp, done, gamma=0.9, reward_scale=10.0)
    torch.testing.assert_close(y, torch.tensor([[1 + 0.9 * 3 + 0.1, 2 + 0 + 0.2]]))


def test_huber_td_loss_with_lap_priorities_has_the_uniform_mse_gradient():
    """2·Huber is δ² up to |δ| = 1 and 2|δ| - 1 beyond. Sampled with P(i) ∝ max(|δ_i|, 1) (LAP's
    priorities, σ = 1) its expected gradient is uniform replay's MSE gradient, up to one
    constant; the MSE under the same sampling weighs large errors |δ| times more."""
    td = torch.tensor([-3.0, -0.5, 0.0, 0.25, 1.0, 4.0], dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(
        td_loss(td, "huber"), torch.tensor([5.0, 0.25, 0.0, 0.0625, 1.0, 7.0], dtype=torch.float64)
    )
    torch.testing.assert_close(td_loss(td, "mse"), td.square())
    p = td.detach().abs().clamp(min=1.0)
    p = p / p.sum()
    uniform_mse = torch.autograd.grad(td_loss(td, "mse").mean(), td)[0]
    lap_huber = torch.autograd.grad((p * td_loss(td, "huber")).sum(), td)[0]
    lap_mse = torch.autograd.grad((p * td_loss(td, "mse")).sum(), td)[0]
    ratio = lap_huber / uniform_mse
    nonzero = td.detach() != 0
    torch.testing.assert_close(ratio[nonzero], ratio[nonzero][:1].expand(int(nonzero.sum())))
    assert not torch.allclose((lap_mse / uniform_mse)[nonzero], (lap_mse / uniform_mse)[nonzero][:1])


@pytest.mark.parametrize(
    ("field", "message"),
    [
        ({"critic_loss": "l1"}, "critic_loss: must be mse or huber"),
        ({"huber_delta": 0.0}, "huber_delta: must be positive"),
        ({"tt_per_td": "cubed"}, "tt_per_td: must be squared or abs"),
        ({"attend_heads": 3}, "attend_heads: 3 does not divide critic_hidden"),
    ],
)
def test_bad_algo_values_are_refused_when_the_learner_is_built(field, message):
    with pytest.raises(ConfigError, match=message):
        MAAC(MAACConfig(**field), N, D, 7, seed=0)


def test_policy_loss_gradient_is_the_reference_one():
    logits = torch.randn(2, 4, 7, requires_grad=True)
    log_probs = torch.log_softmax(logits, -1)
    a = torch.tensor([[0, 1, 2, 3], [4, 5, 6, 0]])
    log_pi = log_probs.gather(-1, a.unsqueeze(-1)).squeeze(-1)
    adv = torch.randn(2, 4)
    loss = policy_loss(log_pi, adv, logits, reward_scale=100.0, reg=1e-3)
    expected = sum(
        (log_pi[i] * (log_pi[i] / 100.0 - adv[i]).detach()).mean() + 1e-3 * (logits[i] ** 2).mean()
        for i in range(2)
    )
    torch.testing.assert_close(loss, expected)


@pytest.mark.parametrize("switches", [{}, IMAHAC_SWITCHES, {**IMAHAC_SWITCHES, "critic_loss": "huber"}])
@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_update_round_moves_every_network(switches, precision):
    cfg = MAACConfig(batch_size=64, num_updates=2, precision=precision, **switches)
    algo = MAAC(cfg, N, D, 7, seed=0)
    buf = algo.make_buffer(500, N, D)
    rng = np.random.default_rng(0)
    for _ in range(4):
        buf.push(
            rng.normal(size=(50, N, D)).astype(np.float32),
            rng.integers(0, 7, (50, N)),
            rng.normal(size=(50, N)).astype(np.float32),
            rng.normal(size=(50, N, D)).astype(np.float32),
            rng.random(50) < 0.1,
            np.zeros(50, bool),
        )
    before = {
        k: {n: p.clone() for n, p in getattr(algo, k).named_parameters()}
        for k in ("actor", "critic", "target_critic", "target_actor")
    }
    logs = algo.update(buf)
    assert np.isfinite(list(logs.values())).all()
    assert algo.updates == 2
    for k, params in before.items():
        moved = [n for n, p in getattr(algo, k).named_parameters() if not torch.equal(p, params[n])]
        assert moved, f"{k} did not change"
    actions = algo.act(rng.normal(size=(3, N, D)).astype(np.float32), explore=True)
    assert actions.shape == (3, N) and actions.dtype == np.int64 and actions.min() >= 0 and actions.max() < 7


def test_td_sq_is_the_unweighted_squared_error_that_q_loss_weights():
    """td_sq = Σ_i mean_B δ², what q_loss is without weights or the attention penalty; with
    importance-sampling weights q_loss weighs each sample's δ² and td_sq does not."""
    rng = np.random.default_rng(0)
    b = 32
    batch = Batch(
        obs=rng.normal(size=(b, N, D)).astype(np.float32),
        act=rng.integers(0, 7, (b, N)),
        rew=rng.normal(size=(b, N)).astype(np.float32),
        next_obs=rng.normal(size=(b, N, D)).astype(np.float32),
        done=np.zeros(b, np.float32),
        index=np.arange(b),
    )
    weight = np.linspace(0.1, 1.0, b).astype(np.float32)
    logs = {}
    for name, w in (("plain", None), ("weighted", weight)):
        algo = MAAC(MAACConfig(batch_size=b, attend_reg=0.0, precision="fp32"), N, D, 7, seed=0)
        logs[name], td_sq_per_item = algo.update_step(dataclasses.replace(batch, weight=w))
    assert logs["plain"]["td_sq"] == pytest.approx(logs["plain"]["q_loss"], rel=1e-5)
    assert logs["weighted"]["td_sq"] == pytest.approx(logs["plain"]["td_sq"], rel=1e-5)
    assert logs["weighted"]["td_sq"] == pytest.approx(N * td_sq_per_item.mean(), rel=1e-5)
    assert logs["weighted"]["q_loss"] < 0.9 * logs["weighted"]["td_sq"]


def test_reward_scale_anneals_geometrically_then_holds():
    algo = MAAC(
        MAACConfig(reward_scale=100.0, reward_scale_start=10.0, reward_scale_anneal_updates=4), N, D, 7, 0
    )
    seen = []
    for k in range(6):
        algo.updates = k
        seen.append(algo.reward_scale())
    np.testing.assert_allclose(seen, [10, 10 * 10**0.25, 10 * 10**0.5, 10 * 10**0.75, 100, 100])
    assert MAAC(MAACConfig(reward_scale=100.0), N, D, 7, 0).reward_scale() == 100.0  # off by default


def test_update_waits_for_a_full_batch():
    algo = MAAC(MAACConfig(batch_size=64), N, D, 7, seed=0)
    buf = algo.make_buffer(100, N, D)
    buf.push(
        np.zeros((10, N, D), np.float32),
        np.zeros((10, N)),
        np.zeros((10, N), np.float32),
        np.zeros((10, N, D), np.float32),
        np.zeros(10, bool),
        np.zeros(10, bool),
    )
    assert algo.update(buf) == {}


def test_every_tt_per_field_reaches_the_buffer():
    cfg = MAACConfig(
        tt_per=True,
        tt_per_k=0.5,
        tt_per_eps=1e-3,
        tt_per_sigma=0.3,
        tt_per_time_unit_steps=77.0,
        tt_per_td="abs",
        tt_per_floor=1.0,
        tt_per_new_priority="max_stored",
        importance_sampling=True,
        is_beta=0.9,
    )
    spec = MAAC(cfg, N, D, 7, seed=0).make_buffer(10, N, D).priority
    assert (spec.k, spec.eps, spec.sigma, spec.time_unit_steps) == (0.5, 1e-3, 0.3, 77.0)
    assert (spec.td, spec.floor, spec.new_priority) == ("abs", 1.0, "max_stored")
    assert (spec.importance_sampling, spec.is_beta) == (True, 0.9)


# The parameter and buffer layout of the paper config (5 UAVs, obs 84, hidden 128): what the
# checkpoints of running trainings hold. Speed work fuses at compute time and keeps this.
_CRITIC = {
    "sa_norm.running_mean": (5, 1, 91),
    "sa_norm.running_var": (5, 1, 91),
    "sa_enc.weight": (5, 91, 128),
    "sa_enc.bias": (5, 1, 128),
    "s_norm.running_mean": (5, 1, 84),
    "s_norm.running_var": (5, 1, 84),
    "s_enc.weight": (5, 84, 128),
    "s_enc.bias": (5, 1, 128),
    "key.weight": (128, 128),
    "query.weight": (128, 128),
    "value.weight": (128, 128),
    "value.bias": (128,),
}
_LAYOUT = {
    "maac": (
        {
            "norm.running_mean": (5, 1, 84),
            "norm.running_var": (5, 1, 84),
            "fc1.weight": (5, 84, 128),
            "fc1.bias": (5, 1, 128),
            "fc2.weight": (5, 128, 128),
            "fc2.bias": (5, 1, 128),
            "fc3.weight": (5, 128, 7),
            "fc3.bias": (5, 1, 7),
        },
        {
            **_CRITIC,
            "fc1.weight": (5, 256, 128),
            "fc1.bias": (5, 1, 128),
            "fc2.weight": (5, 128, 7),
            "fc2.bias": (5, 1, 7),
        },
    ),
    "imahac": (
        {
            "norm.running_mean": (5, 1, 84),
            "norm.running_var": (5, 1, 84),
            "encoders.0.weight": (5, 27, 64),
            "encoders.0.bias": (5, 1, 64),
            "encoders.1.weight": (5, 9, 64),
            "encoders.1.bias": (5, 1, 64),
            "encoders.2.weight": (5, 48, 64),
            "encoders.2.bias": (5, 1, 64),
            "fc1.weight": (5, 192, 128),
            "fc1.bias": (5, 1, 128),
            "fc2.weight": (5, 128, 7),
            "fc2.bias": (5, 1, 7),
        },
        {
            **_CRITIC,
            "dissim.fc.weight": (5, 512, 32),
            "dissim.fc.bias": (5, 1, 32),
            "fc1.weight": (5, 288, 128),
            "fc1.bias": (5, 1, 128),
            "ln.weight": (5, 1, 128),
            "ln.bias": (5, 1, 128),
            "fc2.weight": (5, 128, 7),
            "fc2.bias": (5, 1, 7),
        },
    ),
}


@pytest.mark.parametrize("algo", ["maac", "imahac"])
def test_state_dict_layout_stays_what_existing_checkpoints_hold(algo):
    switches = IMAHAC_SWITCHES if algo == "imahac" else {}
    a = MAAC(MAACConfig(**switches), 5, 84, 7, seed=0)
    actor, critic = _LAYOUT[algo]
    state = a.state_dict()
    for name, layout in (
        ("actor", actor),
        ("target_actor", actor),
        ("critic", critic),
        ("target_critic", critic),
    ):
        assert {k: tuple(v.shape) for k, v in state[name].items()} == layout, name
    for opt, net in (("actor_opt", "actor"), ("critic_opt", "critic")):
        n_params = sum("running" not in k for k in state[net])  # buffers are not optimised
        assert [len(g["params"]) for g in state[opt]["param_groups"]] == [n_params]
    b = MAAC(MAACConfig(**switches), 5, 84, 7, seed=1)
    b.load_state_dict(state)
    for k, v in b.critic.state_dict().items():
        torch.testing.assert_close(v, state["critic"][k])
