"""The scripted planner's reward per term, per agent and finished episode, on the paper world
under both rule variants (seed 1, 20 worlds, 1000 steps each): where the returns differ."""

import numpy as np

from uavlds.config import load_config
from uavlds.env import VectorEnv
from uavlds.heuristic import HeuristicPolicy
from uavlds.world import REWARD_TERMS

for rules in ("reference", "uavlds-v1"):
    cfg = load_config(f"results/world-rules-reference-vs-v1/paper-{rules}.yaml")
    env = VectorEnv(20, cfg, seed=1)
    env.reset()
    planner = HeuristicPolicy(env.world)
    running = np.zeros((20, len(REWARD_TERMS)))
    finished, episodes = np.zeros(len(REWARD_TERMS)), 0
    for _ in range(cfg.episode_steps):
        _, _, term, trunc, info = env.step(planner.act())
        running += np.stack([info["reward_terms"][k].mean(-1) for k in REWARD_TERMS], -1)
        done = term | trunc
        finished += running[done].sum(0)
        episodes += int(done.sum())
        running[done] = 0.0
    per_episode = finished / episodes
    print(
        rules, f"({episodes} episodes):", ", ".join(f"{k} {v:.1f}" for k, v in zip(REWARD_TERMS, per_episode))
    )
