"""MAPPO (Yu et al. 2022): PPO with per-agent actors and one shared centralised value function.

Each UAV keeps its own actor π_i(o_i) (stacked, like every learner here); one value network
V(s) reads the global state s = every agent's observation and returns one value per agent
(the rewards are per agent). The trainer stores every transition in its buffer and calls
:meth:`MAPPO.update` every ``train.steps_per_update`` env steps; the update waits until
``rollout_steps`` fresh env steps are in the buffer and then reads them back in time order
with ``buffer.last(T, E)``. On- and off-policy learners therefore count env steps the same
way: one step of E worlds is E env steps, whoever learns from it (docs/baselines.md).

The math, in CleanRL's ppo.py order: GAE as an explicit reversed loop over time, the clipped
surrogate ``max(-A ratio, -A clip(ratio))``, the value MSE and an entropy bonus.

Behaviour log-probabilities are not stored: they are recomputed at the start of the update
from the same weights and the same (frozen) input normalisation the rollout used, so they
equal the behaviour policy's exactly. The inputs' running statistics move once per update,
after the epochs (:meth:`MAPPO._refresh_input_statistics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from uavlds.learn.actors import MLPActor
from uavlds.learn.common.critics import StackedMLP
from uavlds.learn.common.nets import generator, restore_generator, to_device, to_host
from uavlds.learn.common.replay import ReplayBuffer
from uavlds.learn.maac import rollout_actions


@dataclass(frozen=True)
class MAPPOConfig:
    """Hyper-parameters: Table 2 where it gives them (lr, γ, hidden, batch), else MAPPO's
    and CleanRL's defaults."""

    rollout_steps: int = 2048
    """Env steps (summed over the envs) per PPO iteration; rounded up to whole update rounds."""
    batch_size: int = 1024
    """Joint transitions per minibatch (Table 2's batch size)."""
    update_epochs: int = 10
    """Passes over each rollout (MAPPO: 10 or 15)."""
    pol_hidden: int = 128
    """Width of the actors (Table 2)."""
    critic_hidden: int = 128
    """Width of the value network (Table 2)."""
    lr: float = 1e-3
    """Adam learning rate of actors and value network (Table 2: 0.001)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    gae_lambda: float = 0.95
    """GAE λ (MAPPO, CleanRL)."""
    clip_coef: float = 0.2
    """Surrogate clipping ε (MAPPO, CleanRL)."""
    ent_coef: float = 0.01
    """Entropy bonus weight (MAPPO, CleanRL)."""
    vf_coef: float = 0.5
    """Value loss weight (CleanRL)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip (CleanRL)."""
    norm_adv: bool = True
    """Normalise advantages per minibatch (CleanRL)."""
    norm_rewards: bool = True
    """Divide rewards by the buffer's per-agent std (no mean shift: it would change the task)."""

    def validate(self) -> None:
        from uavlds.config import ConfigError

        for name in ("rollout_steps", "batch_size", "update_epochs", "pol_hidden", "critic_hidden"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        if not 0 <= self.gamma <= 1 or not 0 <= self.gae_lambda <= 1 or self.clip_coef <= 0:
            raise ConfigError(
                "gamma/gae_lambda/clip_coef: need 0 <= gamma, gae_lambda <= 1 and clip_coef > 0"
            )


# ----------------------------------------------------------------------------- losses


def gae(
    rew: torch.Tensor,
    value: torch.Tensor,
    next_value: torch.Tensor,
    done: torch.Tensor,
    end: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a rollout of auto-resetting worlds.

    Args:
        rew, value, next_value: (T, E, N); ``next_value`` is V of the step's true next
            observation (the last one of a finished episode, not the next episode's first).
        done: (T, E) 1 where the episode terminated (no bootstrap).
        end: (T, E) 1 where the episode ended for any reason (termination or the step limit):
            the advantage does not flow back across it.
    Returns:
        (advantages, returns = advantages + value), (T, E, N) each.
    """
    nextnonterminal = (1.0 - done).unsqueeze(-1)
    nextnotend = (1.0 - end).unsqueeze(-1)
    delta = rew + gamma * next_value * nextnonterminal - value
    adv = torch.zeros_like(rew)
    lastgaelam = torch.zeros_like(rew[0])
    for t in reversed(range(rew.shape[0])):
        lastgaelam = delta[t] + gamma * lam * nextnotend[t] * lastgaelam
        adv[t] = lastgaelam
    return adv, adv + value


def clipped_surrogate(ratio: torch.Tensor, adv: torch.Tensor, clip_coef: float) -> torch.Tensor:
    """PPO's policy loss mean(max(-A·ratio, -A·clip(ratio, 1 ± ε)))."""
    pg_loss1 = -adv * ratio
    pg_loss2 = -adv * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    return torch.max(pg_loss1, pg_loss2).mean()


# ----------------------------------------------------------------------------- networks


class CentralValue(nn.Module):
    """V(s) for every agent from the global state: (B, N*D) -> (B, N)."""

    def __init__(self, n_agents: int, obs_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = StackedMLP(1, n_agents * obs_dim, hidden, n_agents)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (B, N, D) -> (B, N)."""
        return self.net(obs.flatten(1).unsqueeze(0)).squeeze(0)


# ----------------------------------------------------------------------------- algorithm


class MAPPO:
    """MAPPO behind the trainer's ``Algorithm`` interface (see the module docstring)."""

    on_policy = True

    def __init__(
        self, cfg: MAPPOConfig, n_agents: int, obs_dim: int, n_actions: int, seed: int, device: str = "cpu"
    ) -> None:
        cfg.validate()
        self.cfg, self.n, self.device = cfg, n_agents, torch.device(device)
        torch.manual_seed(seed)
        self.gen = generator(self.device, seed + 1)
        self.actor = MLPActor(n_agents, obs_dim, n_actions, cfg.pol_hidden)
        self.value = CentralValue(n_agents, obs_dim, cfg.critic_hidden)
        for net in (self.actor, self.value):
            net.to(self.device).eval()  # input normalisation is frozen except in _refresh_input_statistics
        self.opt = torch.optim.Adam([*self.actor.parameters(), *self.value.parameters()], lr=cfg.lr, eps=1e-5)
        self.n_envs = 0  # E, seen by act(); the rollout is (T, E)
        self.consumed = 0  # buffer.pushed at the end of the last rollout used
        self.updates = 0

    # --- the trainer's interface

    def make_buffer(
        self, capacity: int, n_agents: int, obs_dim: int, obs_dtype: str = "float32"
    ) -> ReplayBuffer:
        if capacity < self.cfg.rollout_steps:
            from uavlds.config import ConfigError

            raise ConfigError(
                f"train.buffer_size: {capacity} cannot hold MAPPO's rollout of {self.cfg.rollout_steps} steps"
            )
        return ReplayBuffer(capacity, n_agents, obs_dim, obs_dtype=obs_dtype)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """(E, N, D) -> (E, N) int64: a sample of π (explore) or its argmax."""
        if explore:
            self.n_envs = obs.shape[0]
        return rollout_actions(self.actor, obs, self.gen, explore)

    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        fresh = buffer.pushed - self.consumed
        if fresh < self.cfg.rollout_steps:
            return {}
        self.consumed = buffer.pushed
        roll = buffer.last(fresh // self.n_envs, self.n_envs)
        if self.cfg.norm_rewards:
            _, std = buffer.reward_stats()
            roll["rew"] = roll["rew"] / np.where(std > 0, std, 1.0).astype(np.float32)
        return self.update_rollout(roll)

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "value": self.value.state_dict(),
            "opt": self.opt.state_dict(),
            "gen": self.gen.get_state(),
            "n_envs": self.n_envs,
            "consumed": self.consumed,
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for k in ("actor", "value", "opt"):
            getattr(self, k).load_state_dict(state[k])
        restore_generator(self.gen, state["gen"])
        self.n_envs, self.consumed, self.updates = (int(state[k]) for k in ("n_envs", "consumed", "updates"))

    # --- one PPO iteration

    def log_probs(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, N, D), act (B, N) -> (log π(a|o), entropy), (B, N) each."""
        log_p = torch.log_softmax(self.actor(obs), -1)
        return log_p.gather(-1, act.unsqueeze(-1)).squeeze(-1), -(log_p.exp() * log_p).sum(-1)

    def update_rollout(self, roll: dict[str, np.ndarray]) -> dict[str, float]:
        """PPO epochs on a (T, E, ...) rollout (the arrays of ``ReplayBuffer.last``)."""
        c = self.cfg
        t_len, e = roll["act"].shape[:2]
        obs, next_obs, act, rew, done, end = to_device(
            [
                roll["obs"].astype(np.float32, copy=False),
                roll["next_obs"].astype(np.float32, copy=False),
                roll["act"].astype(np.int64),
                roll["rew"].astype(np.float32, copy=False),
                roll["done"].astype(np.float32),
                (roll["done"] | roll["trunc"]).astype(np.float32),
            ],
            self.device,
        )
        obs, next_obs, act = obs.flatten(0, 1), next_obs.flatten(0, 1), act.flatten(0, 1)  # (T*E, ...)
        with torch.no_grad():
            old_log_pi, _ = self.log_probs(obs, act)
            value = self.value(obs).view(t_len, e, self.n)
            next_value = self.value(next_obs).view(t_len, e, self.n)
            adv, ret = gae(rew, value, next_value, done, end, c.gamma, c.gae_lambda)
        b_adv, b_ret, b_value = adv.flatten(0, 1), ret.flatten(0, 1), value.flatten(0, 1)

        # ALGO LOGIC: epochs of minibatch steps on the clipped surrogate + value + entropy
        n_rows = len(obs)
        clipfracs, approx_kl = [], torch.zeros((), device=self.device)
        for _ in range(c.update_epochs):
            perm = torch.randperm(n_rows, generator=self.gen, device=self.device)
            for start in range(0, n_rows, c.batch_size):
                mb = perm[start : start + c.batch_size]
                new_log_pi, entropy = self.log_probs(obs[mb], act[mb])
                logratio = new_log_pi - old_log_pi[mb]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > c.clip_coef).float().mean())
                mb_adv = b_adv[mb]
                if c.norm_adv and len(mb) > 1:
                    mb_adv = (mb_adv - mb_adv.mean(0)) / (mb_adv.std(0) + 1e-8)
                pg_loss = clipped_surrogate(ratio, mb_adv, c.clip_coef)
                v_loss = 0.5 * (self.value(obs[mb]) - b_ret[mb]).square().mean()
                entropy_loss = entropy.mean()
                loss = pg_loss - c.ent_coef * entropy_loss + c.vf_coef * v_loss
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(
                    [*self.actor.parameters(), *self.value.parameters()], c.max_grad_norm
                )
                self.opt.step()
        self._refresh_input_statistics(obs)
        self.updates += 1
        var_y = b_ret.var()
        explained_var = torch.where(var_y > 0, 1.0 - (b_ret - b_value).var() / var_y, float("nan"))
        return to_host(
            {
                "pol_loss": pg_loss,
                "v_loss": v_loss,
                "entropy": entropy_loss,
                "approx_kl": approx_kl,
                "clipfrac": torch.stack(clipfracs).double().mean(),
                "explained_variance": explained_var,
            }
        )

    @torch.no_grad()
    def _refresh_input_statistics(self, obs: torch.Tensor) -> None:
        """Move the actors' and the value net's input normalisation towards this rollout's
        statistics; the next rollout and update then share them. The momentum is
        max(0.1, 1 / iterations) so the first rollouts set the statistics rather than nudge them."""
        momentum = max(0.1, 1.0 / (self.updates + 1))
        self.actor.norm.momentum = self.value.net.norm.momentum = momentum
        self.actor.norm.train()
        self.actor.norm(obs.transpose(0, 1))
        self.actor.norm.eval()
        self.value.net.norm.train()
        self.value.net.norm(obs.flatten(1).unsqueeze(0))
        self.value.net.norm.eval()
