"""Replay of joint transitions: uniform (MAAC) or TT-PER (IMAHAC), with reward normalisation.

One slot holds one joint transition of all N agents: ``obs (N, D)``, ``act (N,)``,
``rew (N,)``, ``next_obs (N, D)``, ``done`` (the episode terminated: no bootstrap) and
``trunc`` (it hit the step limit). Sampled rewards are normalised per agent by the mean and
(population) std of all rewards in the buffer, as MAAC's buffer does; the sums behind them are
kept incrementally, so this is O(1) per sample instead of a pass over 10^6 rows.

TT-PER (paper eqs. 3-4): each slot has a priority ``p_i = δ_i² (1 - e^{-K T_i}) + ε`` and is
sampled with probability ``p_i^σ / Σ_k p_k^σ`` from a :class:`SumTree`. Two readings of
``T_i`` (:attr:`PrioritySpec.time`, docs/learning.md):

* ``stored`` (the paper's words): the time at which the slot was written,
  ``1 + floor(env_steps_so_far / time_unit_steps)``, fixed from then on. 1 for the first unit,
  growing during training; the factor ``1 - e^{-K T}`` is >= 0.98 from T = 5 on, so after a
  few units it no longer tells old from recent experience.
* ``age``: ``T_i = time_scale · (1 - (age_i - 1) / n)``, with age_i the transitions pushed
  since slot i was written (1 for the newest) and n the slots stored: the newest slot has
  T = time_scale, the oldest T ~ 0 and factor ~ 0, at every point of a run. Every slot's T
  moves with each push, so the buffer keeps each slot's error term and rebuilds the tree's
  leaves from it once per batch of pushes (the first sample after them).

New slots get the largest priority seen so far (standard PER; or the largest still stored),
and the priorities of the sampled slots are refreshed after each update.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from uavlds.learn.common.sumtree import SumTree


def tt_per_priority(err: np.ndarray, time_t: np.ndarray, k: float, eps: float) -> np.ndarray:
    """Paper eq. 4: ``p = δ² · (1 - exp(-K · T)) + ε``; ``err`` (B,) is δ² (or |δ|, see
    :attr:`PrioritySpec.td`)."""
    return err * (1.0 - np.exp(-k * time_t)) + eps


def _float32(a: np.ndarray) -> np.ndarray:
    """``a`` as float32. float16 rows are widened by torch, to the same values: 28 µs for a
    batch of 1024 x 5 x 84 against 420 µs for numpy's ``astype`` (2 threads), which was a
    third of the time to sample a batch."""
    return a if a.dtype == np.float32 else torch.from_numpy(a).float().numpy()


@dataclass(frozen=True)
class PrioritySpec:
    """TT-PER settings (the paper's K, ε, σ; the unit of T; importance sampling)."""

    k: float = 0.95
    eps: float = 1e-4
    sigma: float = 0.6
    time_unit_steps: float = 1000.0
    importance_sampling: bool = False
    is_beta: float = 0.4
    new_priority: Literal["max_seen", "max_stored"] = "max_seen"
    """A new slot's priority: ``max_seen`` (the largest ever assigned) or ``max_stored`` (the
    largest leaf now: one O(n) pass per update round, ~0.2 ms for 5·10^5 slots; the tree
    keeps no max)."""
    td: Literal["squared", "abs"] = "squared"
    """The error term of the priority: ``squared`` (δ², paper eq. 4) or ``abs`` (|δ|)."""
    floor: float = 0.0
    """Lower bound of the error term (0: none, the paper). With ``td="abs"`` and 1 this is
    LAP's ``max(|δ|, 1)`` (Fujimoto et al., 2020): the many slots with small errors are
    sampled alike and only the large errors more often."""
    time: Literal["stored", "age"] = "stored"
    """What T_i is (module docstring): the write time in ``time_unit_steps`` (``stored``) or
    the slot's age relative to the buffer's contents, scaled to ``time_scale`` (``age``)."""
    time_scale: float = 1.0
    """``age``: T of the newest slot (1: the paper's initial value of T)."""


@dataclass
class Batch:
    """Sampled transitions, batch-major numpy arrays (B = batch size)."""

    obs: np.ndarray  # (B, N, D) float32
    act: np.ndarray  # (B, N) int64
    rew: np.ndarray  # (B, N) float32, normalised if asked
    next_obs: np.ndarray  # (B, N, D) float32
    done: np.ndarray  # (B,) float32, 1 where the episode terminated
    index: np.ndarray  # (B,) slot indices, for priority updates
    weight: np.ndarray | None = None  # (B,) importance-sampling weights (TT-PER with IS only)


class ReplayBuffer:
    """Ring buffer of ``capacity`` joint transitions; prioritised when ``priority`` is given."""

    def __init__(
        self,
        capacity: int,
        n_agents: int,
        obs_dim: int,
        priority: PrioritySpec | None = None,
        obs_dtype: str = "float32",
    ):
        self.capacity, self.n_agents, self.obs_dim = capacity, n_agents, obs_dim
        # float16 halves the memory of a full 10^6 buffer of 5 UAVs (3.4 GB -> 1.7 GB); the
        # rounding (relative 2^-11, 0.004 u at 8 u) is far below what the policies resolve.
        self.obs = np.zeros((capacity, n_agents, obs_dim), obs_dtype)
        self.next_obs = np.zeros((capacity, n_agents, obs_dim), obs_dtype)
        self.act = np.zeros((capacity, n_agents), np.int8)
        self.rew = np.zeros((capacity, n_agents), np.float32)
        self.done = np.zeros(capacity, np.bool_)
        self.trunc = np.zeros(capacity, np.bool_)
        self.pushed = 0  # transitions ever pushed; the write position is pushed % capacity
        self._rew_sum = np.zeros(n_agents, np.float64)
        self._rew_sq = np.zeros(n_agents, np.float64)
        self.priority = priority
        if priority is not None:
            self.time_t = np.zeros(capacity, np.float32)
            self.tree = SumTree(capacity)
            self.max_priority = 1.0
            self._fresh: list[np.ndarray] = []  # slots pushed since the tree last saw them
            if priority.time == "age":
                # Each slot's error term (δ², or as PrioritySpec.td makes it), from which the
                # leaves are rebuilt as the slots age; new slots take the largest so far.
                self.err = np.zeros(capacity, np.float64)
                self.max_err = 1.0
                self._by_age: np.ndarray | None = None  # the time factors by age, oldest first

    def __len__(self) -> int:
        return min(self.pushed, self.capacity)

    def push(self, obs, act, rew, next_obs, done, trunc) -> None:
        """Append E transitions: obs/next_obs (E, N, D), act/rew (E, N), done/trunc (E,)."""
        e = len(obs)
        idx = (self.pushed + np.arange(e)) % self.capacity
        if self.pushed + e > self.capacity:  # overwritten rows leave the reward statistics
            old = idx[self.pushed + np.arange(e) >= self.capacity]
            self._rew_sum -= self.rew[old].sum(0, dtype=np.float64)
            self._rew_sq -= np.square(self.rew[old], dtype=np.float64).sum(0)
        self.obs[idx], self.next_obs[idx], self.act[idx] = obs, next_obs, act
        self.rew[idx], self.done[idx], self.trunc[idx] = rew, done, trunc
        self._rew_sum += np.asarray(rew, np.float64).sum(0)
        self._rew_sq += np.square(np.asarray(rew, np.float64)).sum(0)
        if self.priority is not None:
            self.time_t[idx] = 1.0 + np.floor(self.pushed / self.priority.time_unit_steps)
            self._fresh.append(idx)
        self.pushed += e

    def reward_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent (mean, population std) of every reward in the buffer, (N,) each."""
        n = len(self)
        mean = self._rew_sum / n
        var = np.maximum(self._rew_sq / n - mean**2, 0.0)
        return mean, np.sqrt(var)

    def sample(self, batch_size: int, rng: np.random.Generator, norm_rewards: bool = True) -> Batch:
        """Uniform (with replacement, as MAAC) or, with priorities, proportional to p^σ."""
        n = len(self)
        weight = None
        if self.priority is None:
            idx = rng.integers(0, n, batch_size)
        else:
            self._flush()
            idx = self.tree.sample(batch_size, rng)
            if self.priority.importance_sampling:
                prob = self.tree.leaves[idx] / self.tree.total
                w = (n * prob) ** (-self.priority.is_beta)
                weight = (w / w.max()).astype(np.float32)  # normalised by the batch's largest
        rew = self.rew[idx]
        if norm_rewards:
            mean, std = self.reward_stats()
            rew = ((rew - mean) / np.where(std > 0, std, 1.0)).astype(np.float32)
        return Batch(
            obs=_float32(self.obs[idx]),
            act=self.act[idx].astype(np.int64),
            rew=rew,
            next_obs=_float32(self.next_obs[idx]),
            done=self.done[idx].astype(np.float32),
            index=idx,
            weight=weight,
        )

    def time_t_now(self, idx: np.ndarray) -> np.ndarray:
        """T_i of the stored slots ``idx`` as of now (:attr:`PrioritySpec.time`; ``stored``:
        the float32 values written, which the priorities are computed from)."""
        spec = self.priority
        if spec.time == "stored":
            return self.time_t[idx]
        age = (self.pushed - 1 - np.asarray(idx, np.int64)) % self.capacity + 1
        return self._age_time_t(age, len(self))

    def _age_time_t(self, age: np.ndarray, n: int) -> np.ndarray:
        """``age``'s T of slots of the given ages (1 = newest) among n stored."""
        return self.priority.time_scale * (1.0 - (age - 1) / n)

    def _slot_factors(self) -> np.ndarray:
        """``age``: the time factor of slots 0 .. n-1, as :meth:`time_factors` computes it.

        The factor depends only on a slot's age rank, so the factors by age are computed once
        per buffer size n (once for good when the buffer is full) and rotated into slot
        order: slot s holds age ``(pushed - s - 1) mod n + 1``.
        """
        n = len(self)
        if self._by_age is None or len(self._by_age) != n:
            by_age = 1.0 - np.exp(-self.priority.k * self._age_time_t(np.arange(1, n + 1), n))
            self._by_age = np.ascontiguousarray(by_age[::-1])  # oldest first
        k = n - self.pushed % n
        return np.concatenate((self._by_age[k:], self._by_age[:k]))

    def time_factors(self, idx: np.ndarray) -> np.ndarray:
        """TT-PER's time factor ``1 - e^{-K T_i}`` of the stored slots ``idx`` as of now."""
        return 1.0 - np.exp(-self.priority.k * self.time_t_now(idx))

    def time_factor_spread(self) -> tuple[float, float, float]:
        """(min, median, max) of the time factor over the stored slots, the median being the
        lower one. The factor never rises with a slot's age, so these are the factors of the
        oldest slot, of the slot of median age and of the newest: O(1) for any buffer."""
        n = len(self)
        ages = np.array([n, n - (n - 1) // 2, 1])
        f = self.time_factors((self.pushed - ages) % self.capacity)
        return float(f[0]), float(f[1]), float(f[2])

    def _flush(self) -> None:
        """Give the slots pushed since the last call the largest priority (``new_priority``),
        in one tree update (per-step tree updates cost more than the rest of a rollout step).
        With ``time: age`` every slot has aged: all leaves are rebuilt."""
        if not self._fresh:
            return
        idx = np.concatenate(self._fresh)
        self._fresh.clear()
        spec = self.priority
        if spec.time == "age":
            n = len(self)
            new_err = self.max_err
            if spec.new_priority == "max_stored":
                self.err[idx] = 0.0  # what they overwrite no longer counts
                new_err = float(self.err[:n].max()) or 1.0
            self.err[idx] = new_err
            self.tree.rebuild((self.err[:n] * self._slot_factors() + spec.eps) ** spec.sigma)
            return
        value = self.max_priority**spec.sigma
        if spec.new_priority == "max_stored":
            value = float(self.tree.leaves[: len(self)].max()) or 1.0
        self.tree.update(idx, np.full(len(idx), value))

    def update_priorities(self, idx: np.ndarray, td_sq: np.ndarray) -> None:
        """Refresh the sampled slots' TT-PER priorities from their squared TD errors (B,)."""
        self._flush()
        spec = self.priority
        err = np.asarray(td_sq, np.float64)
        if spec.td == "abs":
            err = np.sqrt(err)
        err = np.maximum(err, spec.floor)
        if spec.time == "age":
            self.err[idx] = err
            self.max_err = max(self.max_err, float(err.max()))
        p = tt_per_priority(err, self.time_t_now(idx), spec.k, spec.eps)
        self.max_priority = max(self.max_priority, float(p.max()))
        self.tree.update(idx, p**spec.sigma)

    def last(self, n_steps: int, n_envs: int) -> dict[str, np.ndarray]:
        """The latest ``n_steps`` vector-env steps in time order, shaped (T, E, ...).

        For on-policy learners that use the buffer as rollout storage (capacity >= T·E).
        """
        count = n_steps * n_envs
        if count > len(self):
            raise ValueError(f"only {len(self)} transitions stored, {count} asked")
        idx = (self.pushed - count + np.arange(count)) % self.capacity
        shape = (n_steps, n_envs)
        return {
            name: getattr(self, name)[idx].reshape(shape + getattr(self, name).shape[1:])
            for name in ("obs", "act", "rew", "next_obs", "done", "trunc")
        }

    # --- checkpointing: the bulk rows are saved incrementally by uavlds.learn.checkpoint ---

    ROW_FIELDS = ("obs", "next_obs", "act", "rew", "done", "trunc")

    def rows(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows pushed as numbers ``start .. stop-1`` (must still be in the ring)."""
        if start < self.pushed - self.capacity or stop > self.pushed:
            raise ValueError(f"rows {start}..{stop} are not in the buffer")
        idx = np.arange(start, stop) % self.capacity
        out = {name: getattr(self, name)[idx] for name in self.ROW_FIELDS}
        if self.priority is not None:
            out["time_t"] = self.time_t[idx]
        return out

    def write_rows(self, start: int, rows: dict[str, np.ndarray]) -> None:
        """Put back rows saved by :meth:`rows` (checkpoint load; no statistics touched)."""
        n = len(rows["obs"])
        idx = np.arange(start, start + n) % self.capacity
        for name, value in rows.items():
            getattr(self, name)[idx] = value

    def small_state(self) -> dict:
        """Everything but the rows: counters, reward sums, priorities."""
        state = {"pushed": self.pushed, "rew_sum": self._rew_sum.copy(), "rew_sq": self._rew_sq.copy()}
        if self.priority is not None:
            self._flush()
            state["tree"] = self.tree.tree.copy()
            state["max_priority"] = self.max_priority
            if self.priority.time == "age":
                state["err"], state["max_err"] = self.err.copy(), self.max_err
        return state

    def load_small_state(self, state: dict) -> None:
        self.pushed = int(state["pushed"])
        self._rew_sum[:] = state["rew_sum"]
        self._rew_sq[:] = state["rew_sq"]
        if self.priority is not None:
            self.tree.tree[:] = state["tree"]
            self.max_priority = float(state["max_priority"])
            if self.priority.time == "age":
                self.err[:] = state["err"]
                self.max_err = float(state["max_err"])
