"""MAAC (Iqbal & Sha, ICML 2019), ported from the authors' PyTorch code, and IMAHAC's switches.

Reference: github.com/shariqiqbal2810/MAAC (algorithms/attention_sac.py, utils/critics.py,
utils/policies.py, utils/buffer.py, main.py). Every difference from it is listed in
docs/learning.md. All N agents' networks are stacked (see :mod:`uavlds.learn.common.nets`),
so one update is a fixed number of batched kernels whatever N.

In the paper's order: the config, the attention critic, the losses (pure functions), the
update. IMAHAC = this with ``fusion_actor``, ``dissimilarity``, ``pre_ln`` and ``tt_per`` on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from uavlds.learn.actors import FusionActor, MLPActor, StackedActor
from uavlds.learn.common.nets import (
    StackedBatchNorm,
    StackedLayerNorm,
    StackedLinear,
    eval_mode,
    fast_kernels_,
    fp32_linear,
    generator,
    leaky_relu,
    native_bf16,
    one_thread,
    per_agent_clip_grad_norm_,
    restore_generator,
    shared_batch_norm,
    soft_update_,
    to_device,
    to_host,
)
from uavlds.learn.common.replay import Batch, PrioritySpec, ReplayBuffer
from uavlds.learn.imahac import DissimilarityLayer, head_cosine_mean


@dataclass(frozen=True)
class MAACConfig:
    """Hyper-parameters. Defaults: the paper's Table 2 and the reference's main.py."""

    batch_size: int = 1024
    """Transitions per gradient step (Table 2)."""
    num_updates: int = 4
    """Gradient steps (critic, policies, targets) per update round (reference main.py)."""
    critic_hidden: int = 128
    """Width of the critic's encoders and Q head."""
    pol_hidden: int = 128
    """Width of the policies (Table 2: policy hidden dimension)."""
    attend_heads: int = 4
    """Attention heads; each is critic_hidden / attend_heads wide (32)."""
    q_lr: float = 1e-3
    """Critic learning rate (Table 2)."""
    pi_lr: float = 1e-3
    """Policy learning rate (Table 2)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    tau: float = 1e-3
    """Soft target update rate (reference main.py)."""
    reward_scale: float = 100.0
    """Inverse entropy temperature: the target subtracts log π / reward_scale (reference)."""
    reward_scale_start: float | None = None
    """Our addition (None: off, as the reference): reward_scale at the first update, moved
    geometrically to ``reward_scale`` over ``reward_scale_anneal_updates`` gradient steps, so
    the policies explore with a high entropy weight first and end sharp enough to act greedily."""
    reward_scale_anneal_updates: int = 0
    """Gradient steps of that schedule (0: off)."""
    critic_weight_decay: float = 1e-3
    """Adam L2 weight decay of the critic (reference)."""
    critic_loss: Literal["mse", "huber"] = "mse"
    """The critic's loss on each TD error δ: δ² (reference), or δ² up to |δ| = huber_delta
    and linear beyond (twice the Huber loss, so small errors weigh as in MSE; our addition).
    With LAP's priorities (tt_per_td: abs, tt_per_floor: 1) the Huber loss is LAP's pairing:
    a slot sampled |δ| times as often then gets a gradient |δ| times smaller than the squared
    error's, so large errors pull on the critic no more than under uniform replay (exactly as
    much with tt_per_sigma 1; docs/learning.md)."""
    huber_delta: float = 1.0
    """Where critic_loss: huber turns linear, in normalised reward units."""
    attend_reg: float = 1e-3
    """Weight of the attention-logit regulariser mean(logits²) (reference)."""
    policy_reg: float = 1e-3
    """Weight of the policy-logit regulariser mean(logits²) (reference)."""
    critic_clip: float = 10.0
    """Critic gradient-norm clip per agent; the clip is critic_clip * N (reference)."""
    policy_clip: float = 0.5
    """Gradient-norm clip of each policy (reference)."""
    norm_rewards: bool = True
    """Normalise sampled rewards by the buffer's per-agent mean and std (reference buffer)."""
    precision: Literal["auto", "bf16", "fp32"] = "auto"
    """Matmul precision: bf16 (autocast, fp32 weights, fp32 output layers) or fp32. ``auto``
    becomes bf16 where the CPU multiplies bfloat16 natively (AVX512-BF16 or AMX) and fp32
    where it does not (there bf16 is emulated: 34 against 178 GFLOP/s on an Ice Lake core).
    It is resolved when the config is built, so a run's config.yaml and checkpoints record
    the precision it trained with and a resume elsewhere keeps it."""
    fusion_actor: bool = False
    """IMAHAC: per-sensor encoders in the actor (paper eq. 1) instead of MAAC's MLP."""
    sensor_hidden: int = 64
    """IMAHAC: width of each sensor encoder of the fusion actor."""
    fusion_skip: bool = False
    """IMAHAC: the fusion actor's FC1 also sees the normalised observation (our addition)."""
    dissimilarity: bool = False
    """IMAHAC: relu(-cos) dissimilarity layer joined into the Q head input (paper eq. 2)."""
    dissim_dim: int = 32
    """IMAHAC: width of the dissimilarity layer's FC."""
    dissim_cos_of: Literal["embedding", "pre_activation"] = "embedding"
    """IMAHAC: what the dissimilarity weights' cosines compare: the state embeddings SE
    (eq. 2; after the encoder's LeakyReLU two embeddings almost never point apart, so the
    weights are ~all 0) or the state encoder's output before its LeakyReLU (our addition)."""
    dissim_shared_grad: bool = True
    """IMAHAC: scale the state encoders' gradients by 1/N, as MAAC's shared parts, since every
    agent's DV_i reaches them (and, with ``shared_state_encoder``, every agent's Q_i). False
    leaves them unscaled, as without the layer (our addition): with weights ~all 0 their
    gradient is agent j's own, and the 1/N makes the critic's L2 weight decay 5x stronger on
    them, relative to it, than in MAAC."""
    shared_state_encoder: bool = False
    """IMAHAC: one state encoder (Linear + LeakyReLU) for all agents, as paper l.135 says
    ("the state encoder is shared among all agents"); False: MAAC's per-agent encoders. The
    input batch norms stay per agent (they have no weights)."""
    head_dissim_reg: float = 0.0
    """IMAHAC: weight of the head-dissimilarity regulariser (paper l.143): the critic loss
    adds ``head_dissim_reg · mean cos(x_h, x_h')`` over pairs of attention heads h != h' of
    each agent and sample, i.e. it rewards the cosine distance between the heads' outputs.
    0: off (the term is still logged as ``head_dissim``, the mean distance)."""
    pre_ln: bool = False
    """IMAHAC: LayerNorm between the Q head's FC1 and FC2 (paper §4.4)."""
    pre_ln_at: Literal["head", "attention"] = "head"
    """Where pre_ln puts its LayerNorm: between the Q head's FC1 and FC2, or on the
    encodings that enter the attention (the Pre-LN transformer's place: the keys, queries and
    values see normalised encodings, the Q head the raw ones)."""
    tt_per: bool = False
    """IMAHAC: TT-PER replay (paper eqs. 3-4) instead of uniform replay."""
    tt_per_k: float = 0.95
    """TT-PER: K, the weight of time in the priority."""
    tt_per_eps: float = 1e-4
    """TT-PER: ε added to every priority."""
    tt_per_sigma: float = 0.6
    """TT-PER: σ, the sampling exponent (0 = uniform)."""
    tt_per_time_unit_steps: float = 1000.0
    """TT-PER: env steps (summed over envs) per unit of T; T = 1 + floor(steps / unit)."""
    tt_per_time: Literal["stored", "age"] = "stored"
    """TT-PER: what T_i is: the write time, 1 + floor(steps / tt_per_time_unit_steps) (paper
    §4.5's words; the factor saturates after ~5 units), or the slot's age relative to the
    buffer, T_i = tt_per_time_scale · (1 - (age_i - 1) / n), newest slot tt_per_time_scale,
    oldest ~0, throughout a run (our reading; common.replay)."""
    tt_per_time_scale: float = 1.0
    """TT-PER with ``tt_per_time: age``: T of the newest slot (1: the paper's initial T)."""
    tt_per_td: Literal["squared", "abs"] = "squared"
    """TT-PER: the priority's error term: δ² (paper eq. 4) or |δ| (Schaul et al.'s PER)."""
    tt_per_floor: float = 0.0
    """TT-PER: lower bound of the error term (0: none, the paper; 1 with ``abs``: LAP's
    max(|δ|, 1), our addition)."""
    tt_per_new_priority: Literal["max_seen", "max_stored"] = "max_seen"
    """TT-PER: a new slot's priority: the largest ever assigned (standard PER) or the
    largest among the slots stored now (a past spike stops counting once refreshed)."""
    importance_sampling: bool = False
    """TT-PER: weight the critic loss by importance-sampling weights (off: the paper has none)."""
    is_beta: float = 0.4
    """TT-PER: importance-sampling exponent β."""

    def __post_init__(self) -> None:
        if self.precision == "auto":
            object.__setattr__(self, "precision", "bf16" if native_bf16() else "fp32")

    def validate(self, n_agents: int) -> None:
        from uavlds.config import ConfigError

        if self.critic_hidden % self.attend_heads:
            raise ConfigError(f"attend_heads: {self.attend_heads} does not divide critic_hidden")
        if self.precision not in ("bf16", "fp32"):
            raise ConfigError(f"precision: must be auto, bf16 or fp32, got {self.precision!r}")
        for name in ("batch_size", "num_updates", "critic_hidden", "pol_hidden", "sensor_hidden"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        if self.reward_scale <= 0 or (self.reward_scale_start is not None and self.reward_scale_start <= 0):
            raise ConfigError("reward_scale/reward_scale_start: must be positive")
        if self.reward_scale_anneal_updates < 0:
            raise ConfigError(
                f"reward_scale_anneal_updates: must be >= 0, got {self.reward_scale_anneal_updates}"
            )
        if self.dissim_cos_of not in ("embedding", "pre_activation"):
            raise ConfigError(
                f"dissim_cos_of: must be embedding or pre_activation, got {self.dissim_cos_of!r}"
            )
        if self.pre_ln_at not in ("head", "attention"):
            raise ConfigError(f"pre_ln_at: must be head or attention, got {self.pre_ln_at!r}")
        if self.tt_per_td not in ("squared", "abs"):
            raise ConfigError(f"tt_per_td: must be squared or abs, got {self.tt_per_td!r}")
        if self.tt_per_new_priority not in ("max_seen", "max_stored"):
            raise ConfigError(
                f"tt_per_new_priority: must be max_seen or max_stored, got {self.tt_per_new_priority!r}"
            )
        if self.critic_loss not in ("mse", "huber"):
            raise ConfigError(f"critic_loss: must be mse or huber, got {self.critic_loss!r}")
        if self.huber_delta <= 0:
            raise ConfigError(f"huber_delta: must be positive, got {self.huber_delta}")
        if self.tt_per_time not in ("stored", "age"):
            raise ConfigError(f"tt_per_time: must be stored or age, got {self.tt_per_time!r}")
        if self.tt_per_time_scale <= 0:
            raise ConfigError(f"tt_per_time_scale: must be positive, got {self.tt_per_time_scale}")
        if self.head_dissim_reg < 0:
            raise ConfigError(f"head_dissim_reg: must be >= 0, got {self.head_dissim_reg}")
        if self.tt_per_floor < 0:
            raise ConfigError(f"tt_per_floor: must be >= 0, got {self.tt_per_floor}")
        if not 0 < self.tau <= 1 or not 0 <= self.gamma <= 1:
            raise ConfigError("tau/gamma: need 0 < tau <= 1 and 0 <= gamma <= 1")


# ----------------------------------------------------------------------------- critic


class AttentionCritic(nn.Module):
    """MAAC's attention critic (utils/critics.py) for all agents at once.

    Per agent i: a state-action encoder e_i = g(BN([o_i, a_i])) and a state encoder
    s_i = g(BN(o_i)) (g = Linear + LeakyReLU). Shared across agents: per head a query
    W_q s_i, a key W_k e_j and a value LeakyReLU(V e_j + c); agent i attends over the others
    (j != i) with softmax(q·k / sqrt(d_k)). The Q head of agent i maps [s_i, x_i] (x_i the
    heads' attention values, concatenated) to Q_i for every action of agent i, so Q_i never
    sees a_i except through which output is read. IMAHAC: with ``dissimilarity`` the head's
    input is [s_i, x_i, DV_i]; with ``pre_ln`` a LayerNorm sits between FC1 and FC2, or with
    ``pre_ln_at="attention"`` on the encodings that the keys, values and queries are made from.
    """

    def __init__(self, n: int, obs_dim: int, n_actions: int, cfg: MAACConfig) -> None:
        super().__init__()
        h, heads = cfg.critic_hidden, cfg.attend_heads
        self.n, self.heads, self.d_k = n, heads, h // heads
        self.sa_norm = StackedBatchNorm(n, obs_dim + n_actions)
        self.sa_enc = StackedLinear(n, obs_dim + n_actions, h)
        self.s_norm = StackedBatchNorm(n, obs_dim)
        self.s_enc = StackedLinear(1 if cfg.shared_state_encoder else n, obs_dim, h)
        # One Linear per role holds every head's projection side by side (heads * d_k = h).
        self.key = nn.Linear(h, h, bias=False)
        self.query = nn.Linear(h, h, bias=False)
        self.value = nn.Linear(h, h)
        self.dissim = DissimilarityLayer(n, h, cfg.dissim_dim) if cfg.dissimilarity else None
        self.dissim_pre = cfg.dissim_cos_of == "pre_activation"
        head_in = 2 * h + (cfg.dissim_dim if cfg.dissimilarity else 0)
        self.fc1 = StackedLinear(n, head_in, h)
        self.ln = StackedLayerNorm(n, h) if cfg.pre_ln and cfg.pre_ln_at == "head" else None
        attn_ln = cfg.pre_ln and cfg.pre_ln_at == "attention"
        # Their outputs only feed the bf16 key, value and query projections.
        self.sa_ln = StackedLayerNorm(n, h, autocast_out=True) if attn_ln else None
        self.s_ln = StackedLayerNorm(n, h, autocast_out=True) if attn_ln else None
        self.fc2 = StackedLinear(n, h, n_actions)
        self.register_buffer("self_mask", torch.eye(n, dtype=torch.bool), persistent=False)
        # Parameters that every agent's loss reaches: their gradients are scaled by 1/N.
        shared = [self.key, self.query, self.value, self.sa_enc]
        if attn_ln:
            shared.append(self.sa_ln)  # on the keys' and values' path to every agent
        if (cfg.dissimilarity or cfg.shared_state_encoder) and cfg.dissim_shared_grad:
            shared.append(self.s_enc)  # the others' state embeddings feed agent i's DV_i
        self.shared = [p for m in shared for p in m.parameters()]
        self.heads_out: torch.Tensor | None = None
        """The attention heads' outputs of the last forward, (N, B, heads, d_k), in the
        graph: what :func:`uavlds.learn.imahac.head_cosines` reads."""

    def forward(self, obs: torch.Tensor, act_onehot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (N, B, D), act_onehot (N, B, A) -> (Q for every action (N, B, A) fp32,
        attention logits (N_i, N_j, B, heads), unscaled, self entries meaningless)."""
        n, b, _ = obs.shape
        s_in = self.s_norm(obs)
        if self.s_enc.weight.shape[0] == 1:  # one encoder for all agents: agents as rows
            s_pre = self.s_enc(s_in.reshape(1, n * b, -1)).view(n, b, -1)
        else:
            s_pre = self.s_enc(s_in)
        # BN([o_i, a_i]) as [BN(o_i), BN(a_i)]: the same per-feature statistics, and BN(o_i)
        # is the one s_norm just computed inside a shared_batch_norm block.
        sa = leaky_relu(self.sa_enc(self.sa_norm.cat([obs, act_onehot])), inplace=True)
        s = leaky_relu(s_pre, inplace=not self.dissim_pre)  # the pre-activation cosines read s_pre
        sa_attn = sa if self.sa_ln is None else self.sa_ln(sa)
        s_attn = s if self.s_ln is None else self.s_ln(s)
        keys = self.key(sa_attn).view(n, b, self.heads, self.d_k)
        values = leaky_relu(self.value(sa_attn), inplace=True).view(n, b, self.heads, self.d_k)
        queries = self.query(s_attn).view(n, b, self.heads, self.d_k)
        # Logits laid out (i, j, B, heads): the softmax over j then runs over a strided axis,
        # which torch does ~20x faster than over a contiguous axis of length N - 1.
        logits = pair_dots(queries, keys).float()
        scaled = (logits / math.sqrt(self.d_k)).masked_fill(self.self_mask[:, :, None, None], float("-inf"))
        weights = torch.softmax(scaled, dim=1)  # (N_i, N_j, B, heads), zero on j == i
        self.heads_out = attend(weights.to(values.dtype), values)
        attended = self.heads_out.reshape(n, b, -1)
        parts = [s, attended]
        if self.dissim is not None:
            parts.append(self.dissim(s, cos_of=s_pre if self.dissim_pre else s))
        hid = leaky_relu(self.fc1(torch.cat(parts, dim=-1)), inplace=True)
        if self.ln is not None:
            hid = self.ln(hid)
        return fp32_linear(self.fc2, hid), logits

    def attention_penalty(self, logits: torch.Tensor) -> torch.Tensor:
        """Σ_i Σ_heads mean_{batch, j != i}(logit²): the reference's per-agent regulariser, summed."""
        n, _, b, _ = logits.shape
        return logits.square().masked_fill(self.self_mask[:, :, None, None], 0.0).sum() / (b * (n - 1))


class _PairDots(torch.autograd.Function):
    """q (N_i, B, heads, d_k), k (N_j, B, heads, d_k) -> q·k (N_i, N_j, B, heads).

    The forward is torch's einsum (one batched GEMM over B·heads). Autograd's backward of it
    hands the batched GEMM the gradient in the (i, j, B, heads) layout, whose matrices have
    no unit stride, and torch then multiplies the B·heads (N x N) matrices one at a time
    with a copy each; this backward lays the gradient out (B, heads, i, j) first (0.1 M
    floats). Forward + backward of the attention, B = 1024, 1 thread of an AMD EPYC: 9-26 ms
    with this and :func:`attend`'s GEMM, 33-97 ms before (results/learner-speed).
    """

    @staticmethod
    def forward(ctx, q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(q, k)
        return torch.einsum("ibhd,jbhd->ijbh", q, k)

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q, k = ctx.saved_tensors
        g = g.to(q.dtype).permute(2, 3, 0, 1).contiguous()  # (B, heads, i, j)
        dq = torch.matmul(g, k.permute(1, 2, 0, 3)).permute(2, 0, 1, 3)
        dk = torch.matmul(g.transpose(-1, -2), q.permute(1, 2, 0, 3)).permute(2, 0, 1, 3)
        return dq, dk


def pair_dots(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Σ_d q[i, b, h, d] k[j, b, h, d] for every pair of agents: (N_i, N_j, B, heads)."""
    return _PairDots.apply(q, k)


def attend(weights: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Σ_j w_ij v_j: weights (N_i, N_j, B, heads), values (N_j, B, heads, d_k) -> (N_i, B, heads, d_k).

    B·heads batched (N x N) @ (N x d_k) GEMMs, with the weights copied to the (B, heads, i, j)
    layout first (0.1 M floats), so that the GEMM and both products of its backward get
    matrices with a unit stride (see :class:`_PairDots`); the output is a permuted view.
    """
    w = weights.permute(2, 3, 0, 1).contiguous()
    return torch.matmul(w, values.permute(1, 2, 0, 3)).permute(2, 0, 1, 3)


# ----------------------------------------------------------------------------- losses


def soft_q_target(
    rew: torch.Tensor,
    next_q: torch.Tensor,
    next_log_pi: torch.Tensor,
    done: torch.Tensor,
    gamma: float,
    reward_scale: float,
) -> torch.Tensor:
    """y = r + γ Q'(o', a') (1 - done) - log π'(a'|o') / reward_scale; all (N, B), done (B,)."""
    return rew + gamma * next_q * (1.0 - done) - next_log_pi / reward_scale


def td_loss(td: torch.Tensor, kind: str = "mse", delta: float = 1.0) -> torch.Tensor:
    """Per-element critic loss of TD errors (any shape): δ², or 2·Huber(δ) = δ² for
    |δ| <= delta and 2·delta·|δ| - delta² beyond (the same value and slope at |δ| = delta)."""
    if kind == "mse":
        return td.square()
    return 2.0 * F.huber_loss(td, torch.zeros_like(td), reduction="none", delta=delta)


def counterfactual_baseline(all_q: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """b_i = Σ_a π(a|o_i) Q_i(o, (a, a_-i)): (N, B, A) x (N, B, A) -> (N, B)."""
    return (all_q * probs).sum(-1)


def policy_loss(
    log_pi: torch.Tensor, adv: torch.Tensor, logits: torch.Tensor, reward_scale: float, reg: float
) -> torch.Tensor:
    """Σ_i mean_B[log π (log π / reward_scale - A).detach()] + reg · mean(logits_i²), as the reference.

    log_pi, adv: (N, B) for the sampled actions; logits (N, B, A).
    """
    per_agent = (log_pi * (log_pi / reward_scale - adv).detach()).mean(1)
    return (per_agent + reg * logits.square().mean((1, 2))).sum()


def sample_actions(logits: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """One categorical draw per row of (..., A) logits, via the Gumbel-max trick."""
    device = generator.device if generator is not None else logits.device
    u = torch.rand(logits.shape, generator=generator, device=device).clamp_(min=1e-20)
    return torch.argmax(logits.detach().float() - torch.log(-torch.log(u)), dim=-1)


@torch.inference_mode()
def rollout_actions(
    actor: StackedActor, obs: np.ndarray, generator: torch.Generator | None, explore: bool
) -> np.ndarray:
    """(E, N, D) float32 -> (E, N) int64 for every world and agent in one batched pass, on
    the device of the actor's weights (one copy there and one back).

    A sample of π when exploring, its argmax otherwise. The actor runs in eval mode (rollouts
    use the running BatchNorm statistics) and is handed back in the mode it came in.
    """
    device = next(actor.parameters()).device
    with one_thread(), eval_mode(actor):
        logits = actor.forward_stacked(torch.from_numpy(obs).to(device).transpose(0, 1))
        a = sample_actions(logits, generator) if explore else logits.argmax(-1)
    return a.transpose(0, 1).cpu().numpy().astype(np.int64)


# ----------------------------------------------------------------------------- algorithm


class MAAC:
    """MAAC / IMAHAC behind the trainer's :class:`uavlds.learn.common.trainer.Algorithm` interface."""

    on_policy = False

    def __init__(
        self, cfg: MAACConfig, n_agents: int, obs_dim: int, n_actions: int, seed: int, device: str = "cpu"
    ) -> None:
        cfg.validate(n_agents)
        self.cfg, self.n, self.device = cfg, n_agents, torch.device(device)
        torch.manual_seed(seed)
        self.gen = generator(self.device, seed + 1)
        self.rng = np.random.default_rng(seed + 2)  # replay sampling
        actor_cls = FusionActor if cfg.fusion_actor else MLPActor
        actor_kw = {"sensor_hidden": cfg.sensor_hidden, "skip": cfg.fusion_skip} if cfg.fusion_actor else {}
        self.actor: StackedActor = actor_cls(n_agents, obs_dim, n_actions, cfg.pol_hidden, **actor_kw)
        self.target_actor = actor_cls(n_agents, obs_dim, n_actions, cfg.pol_hidden, **actor_kw)
        self.critic = AttentionCritic(n_agents, obs_dim, n_actions, cfg)
        self.target_critic = AttentionCritic(n_agents, obs_dim, n_actions, cfg)
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())
        for net in (self.actor, self.target_actor, self.critic, self.target_critic):
            net.to(self.device).train()  # BatchNorm uses batch statistics in updates, as the reference
            fast_kernels_(net)
        # fused: one kernel for all parameters, 0.3 ms a critic step against 2.9 ms for
        # torch's default per-parameter loop on CPU (the same update up to float rounding).
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.pi_lr, fused=True)
        self.critic_opt = torch.optim.Adam(
            self.critic.parameters(), lr=cfg.q_lr, weight_decay=cfg.critic_weight_decay, fused=True
        )
        self.n_actions = n_actions
        self.updates = 0

    # --- the trainer's interface

    def make_buffer(
        self, capacity: int, n_agents: int, obs_dim: int, obs_dtype: str = "float32"
    ) -> ReplayBuffer:
        c = self.cfg
        spec = None
        if c.tt_per:
            spec = PrioritySpec(
                k=c.tt_per_k,
                eps=c.tt_per_eps,
                sigma=c.tt_per_sigma,
                time_unit_steps=c.tt_per_time_unit_steps,
                importance_sampling=c.importance_sampling,
                is_beta=c.is_beta,
                new_priority=c.tt_per_new_priority,
                td=c.tt_per_td,
                floor=c.tt_per_floor,
                time=c.tt_per_time,
                time_scale=c.tt_per_time_scale,
            )
        return ReplayBuffer(capacity, n_agents, obs_dim, spec, obs_dtype)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """(E, N, D) float32 -> (E, N) int64: a sample of π (explore) or its argmax."""
        return rollout_actions(self.actor, obs, self.gen, explore)

    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One update round: ``num_updates`` x (critic step, policy step, target update)."""
        if len(buffer) < self.cfg.batch_size:
            return {}
        logs: dict[str, float] = {}
        for _ in range(self.cfg.num_updates):
            batch = buffer.sample(self.cfg.batch_size, self.rng, norm_rewards=self.cfg.norm_rewards)
            logs, td_sq = self.update_step(batch)
            if buffer.priority is not None:
                buffer.update_priorities(batch.index, td_sq)
        if buffer.priority is not None:
            spread = buffer.time_factor_spread()
            logs.update(zip(("tt_per_factor_min", "tt_per_factor_median", "tt_per_factor_max"), spread))
        return logs

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "target_actor": self.target_actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "gen": self.gen.get_state(),
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "target_actor", "critic", "target_critic", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        for opt in (self.actor_opt, self.critic_opt):
            for group in opt.param_groups:  # a checkpoint's groups bring their own flags back
                group["fused"], group["foreach"] = True, None
        restore_generator(self.gen, state["gen"])
        self.rng.bit_generator.state = state["rng"]
        self.updates = int(state["updates"])

    # --- one gradient step

    def reward_scale(self) -> float:
        """This step's inverse entropy temperature: ``cfg.reward_scale``, or on the way to it
        from ``reward_scale_start`` (geometric in the number of gradient steps done)."""
        c = self.cfg
        if c.reward_scale_start is None or c.reward_scale_anneal_updates == 0:
            return c.reward_scale
        f = min(1.0, self.updates / c.reward_scale_anneal_updates)
        return c.reward_scale_start * (c.reward_scale / c.reward_scale_start) ** f

    def _autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16")

    def _onehot(self, a: torch.Tensor) -> torch.Tensor:
        """(N, B) -> (N, B, A) float, an agent-major view of batch-major storage."""
        return F.one_hot(a.transpose(0, 1), self.n_actions).float().transpose(0, 1)

    @shared_batch_norm()
    def update_step(self, batch: Batch) -> tuple[dict[str, float], np.ndarray]:
        """Critic step, policy step, soft target update on one batch.

        Returns the logs and each transition's squared TD error averaged over agents (B,),
        which TT-PER turns into priorities. The eight batch norms that see the batch's
        observations normalise them twice in all (``shared_batch_norm``).
        """
        c = self.cfg
        reward_scale = self.reward_scale()
        # Agent-major views (N, B, D) of the batch-major arrays: the batch norms read those.
        weight = [] if batch.weight is None else [batch.weight]
        obs, next_obs, act, rew, done, *weight = to_device(
            [batch.obs, batch.next_obs, batch.act, batch.rew, batch.done, *weight], self.device
        )
        obs, next_obs, act, rew = obs.transpose(0, 1), next_obs.transpose(0, 1), act.T, rew.T  # (N, B, ...)

        # Critic: y from the target policies' sampled next actions and the target critic.
        with torch.no_grad(), self._autocast():
            next_logits = self.target_actor.forward_stacked(next_obs)
            next_a = sample_actions(next_logits, self.gen)
            next_log_pi = torch.log_softmax(next_logits, -1).gather(-1, next_a.unsqueeze(-1)).squeeze(-1)
            next_all_q, _ = self.target_critic(next_obs, self._onehot(next_a))
            next_q = next_all_q.gather(-1, next_a.unsqueeze(-1)).squeeze(-1)
            q_target = soft_q_target(rew, next_q, next_log_pi, done, c.gamma, reward_scale)
        with self._autocast():
            all_q, logits = self.critic(obs, self._onehot(act))
        q = all_q.gather(-1, act.unsqueeze(-1)).squeeze(-1)
        td = q - q_target
        per_item = td_loss(td, c.critic_loss, c.huber_delta)
        if weight:
            per_item = weight[0] * per_item
        q_loss = per_item.mean(1).sum() + c.attend_reg * self.critic.attention_penalty(logits)
        dissim_active = self.critic.dissim.active_fraction() if self.critic.dissim is not None else None
        with torch.set_grad_enabled(c.head_dissim_reg > 0):
            head_cos = head_cosine_mean(self.critic.heads_out)
        if c.head_dissim_reg > 0:
            q_loss = q_loss + c.head_dissim_reg * head_cos
        self.critic_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        with torch.no_grad():
            torch._foreach_mul_([p.grad for p in self.critic.shared if p.grad is not None], 1.0 / self.n)
        q_grad = nn.utils.clip_grad_norm_(self.critic.parameters(), c.critic_clip * self.n)
        self.critic_opt.step()

        # Policies: advantage Q_i(o, a) - b_i against the critic just updated.
        with self._autocast():
            pi_logits = self.actor.forward_stacked(obs)
        log_probs = torch.log_softmax(pi_logits, -1)
        probs = log_probs.exp()
        a = sample_actions(pi_logits, self.gen)
        log_pi = log_probs.gather(-1, a.unsqueeze(-1)).squeeze(-1)
        with torch.no_grad(), self._autocast():
            cur_all_q, _ = self.critic(obs, self._onehot(a))
        adv = cur_all_q.gather(-1, a.unsqueeze(-1)).squeeze(-1) - counterfactual_baseline(
            cur_all_q, probs.detach()
        )
        pi_loss = policy_loss(log_pi, adv, pi_logits, reward_scale, c.policy_reg)
        self.actor_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        pi_grad = per_agent_clip_grad_norm_(list(self.actor.parameters()), c.policy_clip)
        self.actor_opt.step()

        soft_update_(self.target_critic, self.critic, c.tau)
        soft_update_(self.target_actor, self.actor, c.tau)
        self.updates += 1
        entropy = -(probs * log_probs).sum(-1).mean()
        td_sq = td.detach().square()
        logs = {
            "q_loss": q_loss,
            "td_sq": td_sq.mean(1).sum(),
            "pol_loss": pi_loss / self.n,
            "q_grad_norm": q_grad,
            "pi_grad_norm": pi_grad.mean(),
            "entropy": entropy,
            "q_mean": q.mean(),
            "reward_scale": reward_scale,
            "head_dissim": 1.0 - head_cos,
        }
        if dissim_active is not None:
            logs["dissim_active_fraction"] = dissim_active
        return to_host(logs), td_sq.mean(0).cpu().numpy()
