"""MASAC: discrete soft actor-critic with centralised critics and automatic entropy tuning.

Discrete SAC (Christodoulou 2019; CleanRL sac_atari.py) made multi-agent the MADDPG way:
agent i has an actor π_i(o_i) and twin critics Q_{i,k}(s, a_-i) -> one value per own action
(k = 1, 2; ``critics: 1`` keeps one, without the clipped double-Q minimum), where s is every
agent's observation and a_-i the other agents' one-hot actions.
Because the critic outputs every own action at once, the soft expectations over a_i are
exact sums, not samples:

* target   y_i = r_i + γ (1 - d) Σ_a' π_i(a'|o'_i) [min_k Q'_{i,k}(s', a'_-i)(a') - α_i log π_i(a'|o'_i)],
  a'_-i sampled from the other agents' current policies at o';
* critic   Σ_k mean (Q_{i,k}(s, a_-i)(a_i) - y_i)²;
* actor    mean Σ_a π_i(a|o_i) [α_i log π_i(a|o_i) - min_k Q_{i,k}(s, a_-i)(a)] (replayed a_-i);
* α_i      mean Σ_a π_i(a|o_i) · (-α_i) (log π_i(a|o_i) + H̄): α_i falls while the policy's
  entropy is above the target H̄ = target_entropy_scale · log(7), and rises below it.

Docs: docs/baselines.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from uavlds.learn.actors import MLPActor
from uavlds.learn.common.critics import (
    StackedMLP,
    StepResult,
    batch_tensors,
    joint_actions,
    joint_obs,
    update_rounds,
)
from uavlds.learn.common.nets import (
    generator,
    per_agent_clip_grad_norm_,
    restore_generator,
    soft_update_,
    to_host,
)
from uavlds.learn.common.replay import Batch, ReplayBuffer
from uavlds.learn.maac import rollout_actions, sample_actions


@dataclass(frozen=True)
class MASACConfig:
    """Hyper-parameters: Table 2 where it gives them, else CleanRL's discrete SAC."""

    batch_size: int = 1024
    """Transitions per gradient step (Table 2)."""
    num_updates: int = 4
    """Gradient steps per update round (as MAACConfig)."""
    pol_hidden: int = 128
    """Width of the actors (Table 2)."""
    critic_hidden: int = 128
    """Width of the critics (Table 2)."""
    pi_lr: float = 1e-3
    """Actor learning rate (Table 2: 0.001)."""
    q_lr: float = 1e-3
    """Critic learning rate (Table 2)."""
    alpha_lr: float = 1e-3
    """Learning rate of log α (as the other learning rates); 0 keeps α at ``init_alpha``
    (on the small world a fixed 0.1 learned where the tuned α did not: results/masac-small-world)."""
    init_alpha: float = 0.1
    """Initial entropy temperature α of every agent (rewards are normalised to unit std)."""
    target_entropy_scale: float = 0.3
    """Target entropy H̄ as a fraction of the maximum log(7). CleanRL's sac_atari uses 0.89,
    which keeps the policy so near uniform that its argmax (what evaluation plays) is
    arbitrary: on the tiny test world 0.89 crashed the greedy policy into a building ~25
    times an episode after 10k steps, 0.3 not once (docs/baselines.md)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    tau: float = 0.005
    """Soft target update rate (SAC)."""
    critics: int = 2
    """Critics per agent: 2 (twin critics, the minimum of the two in targets and actor steps:
    SAC's clipped double-Q), or 1 (one critic, no minimum, as MAAC's single critic)."""
    grad_clip: float = 10.0
    """Gradient-norm clip of each agent's actor and critics."""
    norm_rewards: bool = True
    """Normalise sampled rewards by the buffer's per-agent mean and std, as MAAC does."""

    def validate(self) -> None:
        from uavlds.config import ConfigError

        for name in ("batch_size", "num_updates", "pol_hidden", "critic_hidden", "init_alpha"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        if self.alpha_lr < 0:
            raise ConfigError(f"alpha_lr: must be 0 (a fixed α) or positive, got {self.alpha_lr}")
        if self.critics not in (1, 2):
            raise ConfigError(f"critics: 1 or 2 critics per agent, got {self.critics}")
        if not 0 < self.tau <= 1 or not 0 <= self.gamma <= 1 or not 0 < self.target_entropy_scale < 1:
            raise ConfigError(
                "tau/gamma/target_entropy_scale: need 0 < tau <= 1, 0 <= gamma <= 1, 0 < scale < 1"
            )


# ----------------------------------------------------------------------------- losses


def soft_value(
    probs: torch.Tensor, log_probs: torch.Tensor, q: torch.Tensor, alpha: torch.Tensor
) -> torch.Tensor:
    """V(s) = Σ_a π(a) [Q(a) - α log π(a)]: probs, log_probs, q (N, B, A), alpha (N,) -> (N, B)."""
    return (probs * (q - alpha.view(-1, 1, 1) * log_probs)).sum(-1)


def critic_loss(q: torch.Tensor, q_target: torch.Tensor) -> torch.Tensor:
    """Σ_i Σ_k mean_B (Q_{i,k} - y_i)²: q (K, N, B) of the K critics per agent, q_target (N, B)."""
    return (q - q_target.detach()).square().mean(-1).sum()


def actor_loss(
    probs: torch.Tensor, log_probs: torch.Tensor, min_q: torch.Tensor, alpha: torch.Tensor
) -> torch.Tensor:
    """Σ_i mean_B Σ_a π(a) [α_i log π(a) - min_k Q(a)] (Q and α held fixed); (N, B, A), alpha (N,)."""
    a = alpha.detach().view(-1, 1, 1)
    return (probs * (a * log_probs - min_q.detach())).sum(-1).mean(1).sum()


def alpha_loss(
    probs: torch.Tensor, log_probs: torch.Tensor, log_alpha: torch.Tensor, target_entropy: float
) -> torch.Tensor:
    """Σ_i mean_B Σ_a π(a) · (-α_i) (log π(a) + H̄): d/dα_i = H_i - H̄ (entropy minus target)."""
    inner = (probs * (log_probs + target_entropy)).detach().sum(-1).mean(1)  # (N,): H̄ - H_i
    return (-log_alpha.exp() * inner).sum()


# ----------------------------------------------------------------------------- algorithm


class MASAC:
    """MASAC behind the trainer's ``Algorithm`` interface."""

    on_policy = False

    def __init__(
        self, cfg: MASACConfig, n_agents: int, obs_dim: int, n_actions: int, seed: int, device: str = "cpu"
    ) -> None:
        cfg.validate()
        self.cfg, self.n, self.n_actions, self.device = cfg, n_agents, n_actions, torch.device(device)
        torch.manual_seed(seed)
        self.gen = generator(self.device, seed + 1)
        self.rng = np.random.default_rng(seed + 2)
        self.actor = MLPActor(n_agents, obs_dim, n_actions, cfg.pol_hidden)
        critic_in = n_agents * (obs_dim + n_actions)  # joint obs + joint action with own slot zeroed
        # The K critics of every agent stacked into one module: rows kN..kN+N-1 are Q_{i,k+1}.
        self.critic = StackedMLP(cfg.critics * n_agents, critic_in, cfg.critic_hidden, n_actions)
        self.target_critic = StackedMLP(cfg.critics * n_agents, critic_in, cfg.critic_hidden, n_actions)
        self.target_critic.load_state_dict(self.critic.state_dict())
        for net in (self.actor, self.critic, self.target_critic):
            net.to(self.device)
        self.log_alpha = torch.full(
            (n_agents,), math.log(cfg.init_alpha), device=self.device, requires_grad=True
        )
        self.target_entropy = cfg.target_entropy_scale * math.log(n_actions)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.pi_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.q_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.updates = 0

    def critic_values(self, critic: StackedMLP, obs: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
        """Every critic's values of every own action: obs (N, B, D), others (N, B, A) one-hot
        actions of each agent -> (K, N, B, A). Agent i's own slot of the joint action is zero."""
        x = torch.cat([joint_obs(obs), joint_actions(torch.zeros_like(others), others)], dim=-1)
        q = critic(x.repeat(self.cfg.critics, 1, 1))
        return q.view(self.cfg.critics, *x.shape[:2], -1)

    def policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(probs, log_probs) of every agent's policy, (N, B, A) each."""
        log_probs = torch.log_softmax(self.actor.forward_stacked(obs), -1)
        return log_probs.exp(), log_probs

    # --- the trainer's interface

    def make_buffer(
        self, capacity: int, n_agents: int, obs_dim: int, obs_dtype: str = "float32"
    ) -> ReplayBuffer:
        return ReplayBuffer(capacity, n_agents, obs_dim, obs_dtype=obs_dtype)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """(E, N, D) -> (E, N) int64: a sample of π (explore) or its argmax."""
        return rollout_actions(self.actor, obs, self.gen, explore)

    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        c = self.cfg
        return update_rounds(self.update_step, buffer, c.batch_size, c.num_updates, self.rng, c.norm_rewards)

    def state_dict(self) -> dict:
        nets = ("actor", "critic", "target_critic", "actor_opt", "critic_opt", "alpha_opt")
        return {
            **{k: getattr(self, k).state_dict() for k in nets},
            "log_alpha": self.log_alpha.detach().clone(),
            "gen": self.gen.get_state(),
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for k in ("actor", "critic", "target_critic", "actor_opt", "critic_opt", "alpha_opt"):
            getattr(self, k).load_state_dict(state[k])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        restore_generator(self.gen, state["gen"])
        self.rng.bit_generator.state = state["rng"]
        self.updates = int(state["updates"])

    # --- one gradient step

    def update_step(self, batch: Batch) -> StepResult:
        c = self.cfg
        obs, next_obs, act, rew, done = batch_tensors(batch, self.device)
        act_1h = F.one_hot(act, self.n_actions).float()
        alpha = self.log_alpha.exp().detach()

        # ALGO LOGIC: soft target from the current policies at o' and the target critics
        with torch.no_grad():
            next_probs, next_log_probs = self.policy(next_obs)
            next_a = F.one_hot(sample_actions(next_log_probs, self.gen), self.n_actions).float()
            next_q = self.critic_values(self.target_critic, next_obs, next_a).amin(0)
            next_v = soft_value(next_probs, next_log_probs, next_q, alpha)
            q_target = rew + c.gamma * (1.0 - done) * next_v
        q_all = self.critic_values(self.critic, obs, act_1h)  # (K, N, B, A)
        q = q_all.gather(-1, act.expand_as(q_all[..., 0]).unsqueeze(-1)).squeeze(-1)  # (K, N, B)
        q_loss = critic_loss(q, q_target)
        self.critic_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        q_grad = per_agent_clip_grad_norm_(list(self.critic.parameters()), c.grad_clip)
        self.critic_opt.step()

        # ALGO LOGIC: actor and temperature on the same batch (replayed a_-i)
        probs, log_probs = self.policy(obs)
        min_q = q_all.detach().amin(0)
        pi_loss = actor_loss(probs, log_probs, min_q, alpha)
        self.actor_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        pi_grad = per_agent_clip_grad_norm_(list(self.actor.parameters()), c.grad_clip)
        self.actor_opt.step()
        a_loss = alpha_loss(probs, log_probs, self.log_alpha, self.target_entropy)
        self.alpha_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        self.alpha_opt.step()

        soft_update_(self.target_critic, self.critic, c.tau)
        self.updates += 1
        entropy = -(probs * log_probs).sum(-1).mean()
        logs = to_host(
            {
                "q_loss": q_loss,
                "pol_loss": pi_loss,
                "alpha_loss": a_loss,
                "alpha": self.log_alpha.detach().exp().mean(),
                "q_grad_norm": q_grad.mean(),
                "pi_grad_norm": pi_grad.mean(),
                "entropy": entropy,
                "q_mean": q[0].mean(),
            }
        )
        return {**logs, **{k: logs[k] / self.n for k in ("q_loss", "pol_loss", "alpha_loss")}}, None
