"""What a policy does on the final evaluation's worlds: its reward per term, its pick-ups and
where they happen, its time low over the ground and its deliveries over the episode.

Usage (from the repository root)::

    .venv/bin/python results/world-rules-effect-on-learning/behaviour.py RUN_OR_RULES ...

Each argument is a training run's folder (its last checkpoint, moves drawn from the policy with
the evaluation's seed, on the world it trained in) or a rule variant (``reference``,
``uavlds-v1``: the scripted heuristic on that variant's small world). The worlds are the final
evaluation's (20 episodes of seed 20,250,521, one at a time in 20 parallel worlds; an episode
that ``uavlds-v1`` terminates early counts up to its end). Printed per policy, means per episode:

* the return per agent of each reward term (``REWARD_TERMS``);
* pick-ups, deliveries, and the contacts of each kind (``EVENTS``);
* the mean height (u) of a UAV at the step it picked a box up (the box waits on the hub under
  ``reference``, 1 u above it under ``uavlds-v1`` in this world);
* the share of UAV-steps below 1 u (the hold floor: only a free UAV gets there);
* deliveries in each 50-step sixth of the episode.

Rows that are 0 for every policy given are left out.
"""

import sys
from pathlib import Path

import numpy as np
import torch

from uavlds.config import config_from_dict, load_config
from uavlds.evaluation import episode_seeds
from uavlds.heuristic import HeuristicPolicy
from uavlds.learn.checkpoint import load_policy
from uavlds.world import EVENTS, REWARD_TERMS, World

SEED, EPISODES, SLICE = 20250521, 20, 50
WORLDS = Path(__file__).resolve().parents[1] / "world-rules-reference-vs-v1"
torch.set_num_threads(1)


def fly(arg: str) -> dict[str, np.ndarray]:
    """Per-episode sums of the policy named by ``arg`` (see the module docstring)."""
    if arg in ("reference", "uavlds-v1"):
        world = World(load_config(WORLDS / f"small-{arg}.yaml"), EPISODES)
        policy = HeuristicPolicy(world)
    else:
        policy = load_policy(arg, sample_seed=SEED)
        world = World(config_from_dict(policy.meta["world"]), EPISODES)
    rows = np.arange(EPISODES, dtype=np.int64)
    world.reset_rows(rows, episode_seeds(SEED, EPISODES))
    obs = world.observe()
    s, steps = world.state, world.config.episode_steps
    running = np.ones(EPISODES, bool)
    terms = np.zeros((EPISODES, len(REWARD_TERMS)))
    events = np.zeros((EPISODES, len(EVENTS)))
    pickup_z, pickups, low = np.zeros(EPISODES), np.zeros(EPISODES), np.zeros(EPISODES)
    by_slice = np.zeros((EPISODES, -(-steps // SLICE)))
    for t in range(steps):
        held_before = s.held.copy()
        res = world.step(policy.act(obs))
        obs = world.observe()
        took = (held_before < 0) & (s.held >= 0) & running[:, None]
        pickup_z += np.where(took, s.pos[..., 2], 0.0).sum(-1)
        pickups += took.sum(-1)
        low += ((s.pos[..., 2] < 1.0) & running[:, None]).sum(-1)
        terms += np.where(running[:, None], res.terms.mean(1), 0.0)
        events += np.where(running[:, None], res.events, 0)
        delivered = res.event_dict()["small_delivered"] + res.event_dict()["big_delivered"]
        by_slice[:, t // SLICE] += np.where(running, delivered, 0)
        running &= ~(res.terminated | res.truncated)
    out = {f"return per agent, {k}": terms[:, i] for i, k in enumerate(REWARD_TERMS)}
    out |= {k: events[:, i] for i, k in enumerate(EVENTS)}
    out["pick-ups (held from none)"] = pickups
    out["height at a pick-up (u)"] = pickup_z / np.maximum(pickups, 1)
    out["share of UAV-steps below 1 u"] = low / (steps * world.n_agents)
    for k in range(by_slice.shape[1]):
        out[f"deliveries, steps {k * SLICE}-{(k + 1) * SLICE}"] = by_slice[:, k]
    return out


def main(args: list[str]) -> None:
    tables = {arg: fly(arg) for arg in args}
    names = [
        f"heuristic, {a}" if a in ("reference", "uavlds-v1") else f"{Path(a).parts[-3]} {Path(a).name}"
        for a in args
    ]
    print("| | " + " | ".join(names) + " |\n" + "|---" * (len(names) + 1) + "|")
    for key in tables[args[0]]:
        if not any(tables[a][key].any() for a in args):
            continue  # e.g. the big-box terms of a world without big boxes
        cells = [
            f"{tables[a][key].mean():.3f}" if "share" in key else f"{tables[a][key].mean():.2f}" for a in args
        ]
        print(f"| {key} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
