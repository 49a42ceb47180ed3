"""DDPG for discrete actions: independent learners, one per UAV (the paper's DDPG baseline).

Every UAV i learns alone, as if the others were part of the environment: an actor
π_i(o_i) -> 7 logits and a critic Q_i(o_i, a_i) that sees only its own observation and its
own action (one-hot). The deterministic policy gradient needs a differentiable action; the
actor's action is a straight-through Gumbel-softmax sample
(:mod:`uavlds.learn.common.gumbel`), as in the MADDPG reference code for discrete actions.
MADDPG (:mod:`uavlds.learn.maddpg`) is this algorithm with centralised critics.

In the paper's order: config, losses (pure functions), the algorithm. Every network is
stacked over the agents (one batched matmul for all N), the actor is MAAC's
(:class:`uavlds.learn.actors.MLPActor`) so that the comparison differs in the learning rule.
Docs: docs/baselines.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from uavlds.learn.actors import MLPActor
from uavlds.learn.common.critics import StackedMLP, StepResult, batch_tensors, update_rounds
from uavlds.learn.common.gumbel import gumbel_softmax
from uavlds.learn.common.nets import (
    generator,
    per_agent_clip_grad_norm_,
    restore_generator,
    soft_update_,
    to_host,
)
from uavlds.learn.common.replay import Batch, ReplayBuffer
from uavlds.learn.maac import rollout_actions


@dataclass(frozen=True)
class DDPGConfig:
    """Hyper-parameters (also MADDPG's). Paper Table 2 where it gives them, else the
    MADDPG reference (openai/maddpg train.py)."""

    batch_size: int = 1024
    """Transitions per gradient step (Table 2)."""
    num_updates: int = 4
    """Gradient steps (critic, actor, targets) per update round (as MAACConfig)."""
    pol_hidden: int = 128
    """Width of the actors (Table 2)."""
    critic_hidden: int = 128
    """Width of the critics (Table 2)."""
    pi_lr: float = 0.01
    """Actor learning rate (Table 2: 0.01 for DDPG and MADDPG)."""
    q_lr: float = 0.01
    """Critic learning rate (Table 2)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    tau: float = 0.01
    """Soft target update rate (MADDPG reference: 1 - 0.99)."""
    gumbel_temperature: float = 1.0
    """Temperature of the relaxed sample whose gradient the actor follows (reference: 1)."""
    policy_reg: float = 1e-3
    """Weight of the logit regulariser mean(logits²) of the actor loss (reference)."""
    grad_clip: float = 0.5
    """Gradient-norm clip of each agent's actor and critic (reference)."""
    norm_rewards: bool = True
    """Normalise sampled rewards by the buffer's per-agent mean and std, as MAAC does."""

    def validate(self) -> None:
        from uavlds.config import ConfigError

        for name in ("batch_size", "num_updates", "pol_hidden", "critic_hidden"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        if not 0 < self.tau <= 1 or not 0 <= self.gamma <= 1 or self.gumbel_temperature <= 0:
            raise ConfigError(
                "tau/gamma/gumbel_temperature: need 0 < tau <= 1, 0 <= gamma <= 1, temperature > 0"
            )


# ----------------------------------------------------------------------------- losses


def td_target(rew: torch.Tensor, next_q: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + γ (1 - done) Q'(o', π'(o')): rew, next_q (N, B), done (B,)."""
    return rew + gamma * (1.0 - done) * next_q


def critic_loss(q: torch.Tensor, q_target: torch.Tensor) -> torch.Tensor:
    """Σ_i mean_B (Q_i - y_i)²: each agent's MSE, summed so each critic gets its own gradient."""
    return (q - q_target.detach()).square().mean(1).sum()


def actor_loss(q_pi: torch.Tensor, logits: torch.Tensor, reg: float) -> torch.Tensor:
    """Σ_i [-mean_B Q_i(·, a_i ~ π_i) + reg · mean(logits_i²)] (reference: pg_loss + 1e-3 p_reg).

    q_pi (N, B): critic values at the actors' straight-through samples; logits (N, B, A).
    """
    return (-q_pi.mean(1) + reg * logits.square().mean((1, 2))).sum()


# ----------------------------------------------------------------------------- algorithm


class DDPG:
    """Independent DDPG learners behind the trainer's ``Algorithm`` interface."""

    on_policy = False
    centralised = False
    """Whether critic i sees every agent's observation and action (MADDPG) or only its own."""

    def __init__(
        self, cfg: DDPGConfig, n_agents: int, obs_dim: int, n_actions: int, seed: int, device: str = "cpu"
    ) -> None:
        cfg.validate()
        self.cfg, self.n, self.n_actions, self.device = cfg, n_agents, n_actions, torch.device(device)
        torch.manual_seed(seed)
        self.gen = generator(self.device, seed + 1)
        self.rng = np.random.default_rng(seed + 2)  # replay sampling
        self.actor = MLPActor(n_agents, obs_dim, n_actions, cfg.pol_hidden)
        self.target_actor = MLPActor(n_agents, obs_dim, n_actions, cfg.pol_hidden)
        critic_in = n_agents * (obs_dim + n_actions) if self.centralised else obs_dim + n_actions
        self.critic = StackedMLP(n_agents, critic_in, cfg.critic_hidden, 1)
        self.target_critic = StackedMLP(n_agents, critic_in, cfg.critic_hidden, 1)
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())
        for net in (self.actor, self.target_actor, self.critic, self.target_critic):
            net.to(self.device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.pi_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.q_lr)
        self.updates = 0

    def critic_input(self, obs: torch.Tensor, own: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
        """Critic i's input: [o_i, a_i] (N, B, D + A). ``others`` is what a centralised critic
        would use for the other agents' actions; independent learners ignore it."""
        return torch.cat([obs, own], dim=-1)

    def q(
        self, critic: nn.Module, obs: torch.Tensor, own: torch.Tensor, others: torch.Tensor
    ) -> torch.Tensor:
        """(N, B) values of every agent's critic."""
        return critic(self.critic_input(obs, own, others)).squeeze(-1)

    # --- the trainer's interface

    def make_buffer(
        self, capacity: int, n_agents: int, obs_dim: int, obs_dtype: str = "float32"
    ) -> ReplayBuffer:
        return ReplayBuffer(capacity, n_agents, obs_dim, obs_dtype=obs_dtype)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """(E, N, D) -> (E, N) int64: a sample of the actor's softmax (what the Gumbel-softmax
        forward pass gives) when exploring, its argmax otherwise."""
        return rollout_actions(self.actor, obs, self.gen, explore)

    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        c = self.cfg
        return update_rounds(self.update_step, buffer, c.batch_size, c.num_updates, self.rng, c.norm_rewards)

    def state_dict(self) -> dict:
        nets = ("actor", "target_actor", "critic", "target_critic", "actor_opt", "critic_opt")
        return {
            **{k: getattr(self, k).state_dict() for k in nets},
            "gen": self.gen.get_state(),
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for k in ("actor", "target_actor", "critic", "target_critic", "actor_opt", "critic_opt"):
            getattr(self, k).load_state_dict(state[k])
        restore_generator(self.gen, state["gen"])
        self.rng.bit_generator.state = state["rng"]
        self.updates = int(state["updates"])

    # --- one gradient step

    def update_step(self, batch: Batch) -> StepResult:
        """Critic step, actor step, soft target updates on one batch."""
        c = self.cfg
        obs, next_obs, act, rew, done = batch_tensors(batch, self.device)
        act_1h = F.one_hot(act, self.n_actions).float()

        # ALGO LOGIC: critic towards y = r + γ Q'(o', a' = onehot of the target actors' sample)
        with torch.no_grad():
            next_a = gumbel_softmax(
                self.target_actor.forward_stacked(next_obs), c.gumbel_temperature, self.gen
            )
            q_target = td_target(rew, self.q(self.target_critic, next_obs, next_a, next_a), done, c.gamma)
        q = self.q(self.critic, obs, act_1h, act_1h)
        q_loss = critic_loss(q, q_target)
        self.critic_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        q_grad = per_agent_clip_grad_norm_(list(self.critic.parameters()), c.grad_clip)
        self.critic_opt.step()

        # ALGO LOGIC: actor ascends Q_i(·, a_i = straight-through sample of π_i); the others'
        # actions (centralised critics only) are the replayed ones, as in MADDPG.
        logits = self.actor.forward_stacked(obs)
        a_pi = gumbel_softmax(logits, c.gumbel_temperature, self.gen)
        pi_loss = actor_loss(self.q(self.critic, obs, a_pi, act_1h), logits, c.policy_reg)
        self.actor_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        pi_grad = per_agent_clip_grad_norm_(list(self.actor.parameters()), c.grad_clip)
        self.actor_opt.step()
        self.critic_opt.zero_grad(set_to_none=True)  # the actor step left gradients on the critic

        soft_update_(self.target_critic, self.critic, c.tau)
        soft_update_(self.target_actor, self.actor, c.tau)
        self.updates += 1
        with torch.no_grad():
            log_p = torch.log_softmax(logits, -1)
            entropy = -(log_p.exp() * log_p).sum(-1).mean()
        logs = {"q_loss": q_loss, "pol_loss": pi_loss, "q_grad_norm": q_grad.mean()}
        logs = to_host({**logs, "pi_grad_norm": pi_grad.mean(), "entropy": entropy, "q_mean": q.mean()})
        return {**logs, "q_loss": logs["q_loss"] / self.n, "pol_loss": logs["pol_loss"] / self.n}, None
