"""Per-UAV behaviour of checkpoints' sampled policies on 4 evaluation worlds: per UAV and
episode, the steps with a collision penalty, the small boxes it delivered, the big deliveries
it was a carrier of, and its share of each of the 7 moves (results/imahac-vs-maac-paper-world/).

Usage: .venv/bin/python results/per_uav.py RUN_DIR...   (from the repository root)
"""

import sys

import numpy as np
import torch

from uavlds.config import config_from_dict
from uavlds.env import VectorEnv
from uavlds.learn.checkpoint import load_checkpoint, load_policy

torch.set_num_threads(1)
for run in sys.argv[1:]:
    pol = load_policy(run, sample_seed=1_000_000)
    world = config_from_dict(load_checkpoint(run)["meta"]["world"])
    env = VectorEnv(4, world, seed=1_000_000)
    obs = env.reset()
    n = env.n_agents
    coll, small, big, acts = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, 7))
    for _ in range(world.episode_steps):
        a = pol.act(obs)
        for i in range(n):
            acts[i] += np.bincount(a[:, i], minlength=7)
        obs, rew, term, trunc, info = env.step(a)
        t = info["reward_terms"]
        coll += (t["collision"] != 0).sum(0)
        small += (t["small_deliver"] != 0).sum(0)
        big += (t["big_deliver"] != 0).sum(0)
    acts /= acts.sum(1, keepdims=True)
    print(run.split("/")[-1], "per UAV and episode:")
    print("   collision steps", np.round(coll / 4, 1), " small delivered", small / 4, " big carried", big / 4)
    print("   move shares per UAV:", [" ".join(f"{x:.2f}" for x in r) for r in acts])
