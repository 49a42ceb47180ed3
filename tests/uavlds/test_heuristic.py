"""The scripted planner ships every box of the default world: the defaults are solvable."""

from uavlds.config import WorldConfig
from uavlds.evaluation import evaluate
from uavlds.heuristic import HeuristicPolicy


def test_heuristic_ships_every_box_on_most_seeds() -> None:
    res = evaluate(lambda env: HeuristicPolicy(env.world), WorldConfig(), episodes=10, seed=0, n_envs=10)
    ep = res.episodes
    assert ep["all_shipped"].sum() >= 8
    assert ep["score"].mean() >= 0.9 * 25.0
    assert ep["uav_collisions"].mean() < 2.0
    assert (
        ep["ship_time_s"][ep["all_shipped"] == 1] < WorldConfig().episode_steps * WorldConfig().dt_s
    ).all()


def test_planning_the_first_worlds_only_gives_their_moves() -> None:
    import numpy as np

    from uavlds.env import VectorEnv

    env = VectorEnv(4, WorldConfig(), seed=3)
    env.reset()
    policy = HeuristicPolicy(env.world)
    for _ in range(30):
        every = policy.act()
        first = policy.act(worlds=2)
        assert first.shape == (2, 5)
        np.testing.assert_array_equal(first, every[:2])
        env.step(every)
