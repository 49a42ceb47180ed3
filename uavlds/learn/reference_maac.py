"""MAAC's update round in the straightforward formulation: the yardstick of the stacked one.

Written the way the reference code is organised (github.com/shariqiqbal2810/MAAC: one
``nn.Sequential`` per agent and encoder, one Linear per attention head, Python loops over
agents and heads, one Adam and one backward per policy, torch's default Adam and clip), from
the same formulas, and not used for training. Two uses:

* ``uavlds bench learn`` times its round next to :class:`uavlds.learn.maac.MAAC`'s,
  alternately in one process, so that a speed-up is a ratio measured under one load;
* the tests copy a stacked learner's weights into it (:meth:`ReferenceMAAC.from_stacked`)
  and check that one update step gives the same gradients and weights at fp32 tolerance.

It covers MAAC (MLP actors, uniform replay, MSE critic loss, no IMAHAC switch). Actions are
drawn with :func:`uavlds.learn.maac.sample_actions` from a generator that is handed in, agent
after agent, which consumes the generator's stream exactly as the stacked draw does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from uavlds.learn.common.replay import Batch
from uavlds.learn.maac import MAAC, MAACConfig, sample_actions


def _encoder(in_dim: int, out_dim: int) -> nn.Sequential:
    """BatchNorm1d(affine=False) -> Linear -> LeakyReLU, as every MAAC encoder."""
    return nn.Sequential(nn.BatchNorm1d(in_dim, affine=False), nn.Linear(in_dim, out_dim), nn.LeakyReLU())


class ReferenceCritic(nn.Module):
    """MAAC's attention critic with one module per agent and per head."""

    def __init__(self, n: int, obs_dim: int, n_actions: int, hidden: int, heads: int) -> None:
        super().__init__()
        d_k = hidden // heads
        self.n, self.d_k = n, d_k
        self.sa_encoders = nn.ModuleList(_encoder(obs_dim + n_actions, hidden) for _ in range(n))
        self.s_encoders = nn.ModuleList(_encoder(obs_dim, hidden) for _ in range(n))
        self.q_heads = nn.ModuleList(
            nn.Sequential(nn.Linear(2 * hidden, hidden), nn.LeakyReLU(), nn.Linear(hidden, n_actions))
            for _ in range(n)
        )
        self.keys = nn.ModuleList(nn.Linear(hidden, d_k, bias=False) for _ in range(heads))
        self.queries = nn.ModuleList(nn.Linear(hidden, d_k, bias=False) for _ in range(heads))
        self.values = nn.ModuleList(
            nn.Sequential(nn.Linear(hidden, d_k), nn.LeakyReLU()) for _ in range(heads)
        )
        self.shared = [
            p for m in (self.keys, self.queries, self.values, self.sa_encoders) for p in m.parameters()
        ]

    def forward(
        self, obs: list[torch.Tensor], act: list[torch.Tensor]
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Per agent (B, D) observations and (B, A) one-hot actions -> per agent Q for every
        action (B, A), and the attention regulariser Σ_i Σ_heads mean(logit²)."""
        sa = [enc(torch.cat((o, a), dim=1)) for enc, o, a in zip(self.sa_encoders, obs, act)]
        s = [enc(o) for enc, o in zip(self.s_encoders, obs)]
        attended: list[list[torch.Tensor]] = [[] for _ in range(self.n)]
        penalty = torch.zeros(())
        for key, query, value in zip(self.keys, self.queries, self.values):
            k = [key(e) for e in sa]
            v = [value(e) for e in sa]
            for i in range(self.n):
                k_i = torch.stack([k[j] for j in range(self.n) if j != i]).permute(1, 2, 0)  # (B, d_k, N-1)
                v_i = torch.stack([v[j] for j in range(self.n) if j != i]).permute(1, 2, 0)
                q_i = query(s[i])
                logits = torch.matmul(q_i.unsqueeze(1), k_i)  # (B, 1, N-1)
                weights = F.softmax(logits / math.sqrt(self.d_k), dim=2)
                attended[i].append((v_i * weights).sum(dim=2))
                penalty = penalty + logits.square().mean()
        all_q = [head(torch.cat((s[i], *attended[i]), dim=1)) for i, head in enumerate(self.q_heads)]
        return all_q, penalty


class ReferencePolicy(nn.Module):
    """MAAC's discrete policy: BatchNorm1d -> FC -> LeakyReLU -> FC -> LeakyReLU -> FC."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.BatchNorm1d(obs_dim, affine=False),
            nn.Linear(obs_dim, hidden),
            nn.LeakyReLU(),
            nn.Linear(hidden, hidden),
            nn.LeakyReLU(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class ReferenceMAAC:
    """The update round of MAAC with per-agent modules (see the module docstring)."""

    def __init__(self, cfg: MAACConfig, n_agents: int, obs_dim: int, n_actions: int) -> None:
        self.cfg, self.n, self.n_actions = cfg, n_agents, n_actions
        h = cfg.critic_hidden

        def policies() -> list[ReferencePolicy]:
            return [ReferencePolicy(obs_dim, n_actions, cfg.pol_hidden) for _ in range(n_agents)]

        self.policies, self.target_policies = policies(), policies()
        self.critic = ReferenceCritic(n_agents, obs_dim, n_actions, h, cfg.attend_heads)
        self.target_critic = ReferenceCritic(n_agents, obs_dim, n_actions, h, cfg.attend_heads)
        for target, source in zip([*self.target_policies, self.target_critic], [*self.policies, self.critic]):
            target.load_state_dict(source.state_dict())
        self.critic_opt = torch.optim.Adam(
            self.critic.parameters(), lr=cfg.q_lr, weight_decay=cfg.critic_weight_decay
        )
        self.policy_opts = [torch.optim.Adam(p.parameters(), lr=cfg.pi_lr) for p in self.policies]

    @classmethod
    def from_stacked(cls, algo: MAAC) -> ReferenceMAAC:
        """A reference learner holding ``algo``'s weights and BatchNorm statistics (fresh
        optimisers): agent i's slice of every stacked layer, head h's rows of the key, query
        and value projections."""
        cfg, n = algo.cfg, algo.n
        obs_dim = algo.critic.s_norm.running_mean.shape[-1]
        ref = cls(cfg, n, obs_dim, algo.n_actions)
        for mine, theirs in ((ref.policies, algo.actor), (ref.target_policies, algo.target_actor)):
            for i, policy in enumerate(mine):
                policy.net.load_state_dict(theirs.agent(i).state_dict(), strict=False)
                _copy_norm(policy.net[0], theirs.norm, i)
        for mine, theirs in ((ref.critic, algo.critic), (ref.target_critic, algo.target_critic)):
            with torch.no_grad():
                for i in range(n):
                    _copy_encoder(mine.sa_encoders[i], theirs.sa_norm, theirs.sa_enc, i)
                    _copy_encoder(mine.s_encoders[i], theirs.s_norm, theirs.s_enc, i)
                    mine.q_heads[i][0].load_state_dict(theirs.fc1.agent(i).state_dict())
                    mine.q_heads[i][2].load_state_dict(theirs.fc2.agent(i).state_dict())
                for hd, rows in enumerate(torch.arange(cfg.critic_hidden).split(mine.d_k)):
                    mine.keys[hd].weight.copy_(theirs.key.weight[rows])
                    mine.queries[hd].weight.copy_(theirs.query.weight[rows])
                    mine.values[hd][0].weight.copy_(theirs.value.weight[rows])
                    mine.values[hd][0].bias.copy_(theirs.value.bias[rows])
        return ref

    def update_step(self, batch: Batch, gen: torch.Generator) -> dict[str, float]:
        """Critic step, the N policy steps, soft target update on one batch."""
        c = self.cfg
        obs = [torch.from_numpy(batch.obs[:, i]) for i in range(self.n)]
        next_obs = [torch.from_numpy(batch.next_obs[:, i]) for i in range(self.n)]
        act = [torch.from_numpy(batch.act[:, i]) for i in range(self.n)]
        rew = [torch.from_numpy(batch.rew[:, i]) for i in range(self.n)]
        done = torch.from_numpy(batch.done)

        next_a, next_log_pi = [], []
        for pi, o in zip(self.target_policies, next_obs):
            logits = pi(o)
            a = sample_actions(logits, gen)
            next_a.append(a)
            next_log_pi.append(F.log_softmax(logits, dim=1).gather(1, a[:, None]).squeeze(1))
        next_q_all, _ = self.target_critic(next_obs, [self._onehot(a) for a in next_a])
        q_all, penalty = self.critic(obs, [self._onehot(a) for a in act])
        q_loss = c.attend_reg * penalty
        for i in range(self.n):
            next_q = next_q_all[i].gather(1, next_a[i][:, None]).squeeze(1)
            target = rew[i] + c.gamma * next_q * (1 - done) - next_log_pi[i] / c.reward_scale
            q_loss = q_loss + F.mse_loss(q_all[i].gather(1, act[i][:, None]).squeeze(1), target.detach())
        self.critic_opt.zero_grad()  # before, not after, the backward: the tests read the gradients
        q_loss.backward()
        for p in self.critic.shared:
            p.grad.mul_(1.0 / self.n)
        nn.utils.clip_grad_norm_(self.critic.parameters(), c.critic_clip * self.n)
        self.critic_opt.step()

        cur_a, probs, log_pi, logits = [], [], [], []
        for pi, o in zip(self.policies, obs):
            out = pi(o)
            a = sample_actions(out, gen)
            cur_a.append(a)
            probs.append(F.softmax(out, dim=1))
            log_pi.append(F.log_softmax(out, dim=1).gather(1, a[:, None]).squeeze(1))
            logits.append(out)
        cur_q_all, _ = self.critic(obs, [self._onehot(a) for a in cur_a])
        for p in self.critic.parameters():
            p.requires_grad_(False)  # the policies' losses must not reach the critic
        for i, (pi, opt) in enumerate(zip(self.policies, self.policy_opts)):
            q = cur_q_all[i].gather(1, cur_a[i][:, None]).squeeze(1)
            adv = q - (cur_q_all[i] * probs[i]).sum(1)
            loss = (log_pi[i] * (log_pi[i] / c.reward_scale - adv).detach()).mean()
            loss = loss + c.policy_reg * logits[i].square().mean()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(pi.parameters(), c.policy_clip)
            opt.step()
        for p in self.critic.parameters():
            p.requires_grad_(True)

        with torch.no_grad():
            for target, source in zip(
                [*self.target_policies, self.target_critic], [*self.policies, self.critic]
            ):
                for t, s in zip(target.parameters(), source.parameters()):
                    t.copy_(t * (1.0 - c.tau) + s * c.tau)
        return {"q_loss": float(q_loss.detach())}

    def _onehot(self, a: torch.Tensor) -> torch.Tensor:
        return F.one_hot(a, self.n_actions).float()


def _copy_norm(norm: nn.BatchNorm1d, stacked, i: int) -> None:
    with torch.no_grad():
        norm.running_mean.copy_(stacked.running_mean[i, 0])
        norm.running_var.copy_(stacked.running_var[i, 0])


def _copy_encoder(enc: nn.Sequential, stacked_norm, stacked_linear, i: int) -> None:
    _copy_norm(enc[0], stacked_norm, i)
    enc[1].load_state_dict(stacked_linear.agent(min(i, stacked_linear.weight.shape[0] - 1)).state_dict())
