"""The two env APIs: the batched VectorEnv and the PettingZoo ParallelEnv."""

import numpy as np
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test

from uavlds.config import WorldConfig
from uavlds.env import VectorEnv, env, parallel_env
from uavlds.world import REWARD_TERMS


def test_vector_env_shapes_and_info() -> None:
    env = VectorEnv(3, seed=0)
    obs = env.reset()
    assert obs.shape == (3, 5, 84) and obs.dtype == np.float32
    assert (env.n_envs, env.n_agents, env.obs_size, env.n_actions) == (3, 5, 84, 7)
    assert env.layout.size == 84 and isinstance(env.config, WorldConfig)
    obs, rew, term, trunc, info = env.step(np.ones((3, 5), np.int64))
    assert rew.shape == (3, 5) and rew.dtype == np.float32
    assert term.shape == trunc.shape == (3,) and term.dtype == bool
    assert set(info["reward_terms"]) == set(REWARD_TERMS)
    np.testing.assert_allclose(sum(info["reward_terms"].values()), rew, atol=1e-5)
    assert info["final_obs"].shape == obs.shape
    assert env.state().shape == (3, 5 * 84)
    np.testing.assert_array_equal(env.state()[1], obs[1].reshape(-1))


def test_vector_env_auto_resets_finished_worlds() -> None:
    env = VectorEnv(2, WorldConfig(episode_steps=4), seed=0)
    first = env.reset().copy()
    for _ in range(3):
        obs, _, _, trunc, info = env.step(np.full((2, 5), 1))
        assert not trunc.any()
    obs, _, term, trunc, info = env.step(np.full((2, 5), 1))
    assert trunc.all() and not term.any()
    np.testing.assert_array_equal(info["episode_steps"], [4, 4])
    assert not np.array_equal(info["final_obs"], obs)  # the finished episode's last view
    assert (env.world.state.steps == 0).all()
    ins = env.layout.slices["ins_pos"]
    assert not np.array_equal(obs[:, :, ins], first[:, :, ins])  # a new episode, new spawns
    np.testing.assert_array_equal(obs, env.world.observe())


def test_vector_env_is_reproducible_bit_for_bit() -> None:
    def run(seed: int) -> np.ndarray:
        env = VectorEnv(4, WorldConfig(episode_steps=30), seed=seed)
        acts = np.random.default_rng(1).integers(0, 7, (80, 4, 5))
        return np.stack([env.step(a)[0] for a in acts])

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_parallel_api() -> None:
    parallel_api_test(parallel_env(WorldConfig(episode_steps=200)), num_cycles=300)


def test_parallel_seed() -> None:
    parallel_seed_test(lambda: parallel_env(WorldConfig(episode_steps=200)), num_cycles=200)


def test_aec_api() -> None:
    api_test(env(WorldConfig(episode_steps=200)), num_cycles=300)


def test_aec_seed() -> None:
    seed_test(lambda: env(WorldConfig(episode_steps=200)), num_cycles=200)


def test_aec_env_flies_the_parallel_env_episode() -> None:
    """Agents act in turn; after the last one the world steps with every move: the same
    observations and rewards as the parallel env's step with those moves."""
    aec, par = env(WorldConfig(episode_steps=30)), parallel_env(WorldConfig(episode_steps=30))
    aec.reset(seed=3)
    obs, _ = par.reset(seed=3)
    rng = np.random.default_rng(0)
    paid = 0.0
    for _ in range(30):
        moves = {a: int(rng.integers(0, 7)) for a in par.agents}
        for agent in moves:
            assert aec.agent_selection == agent
            np.testing.assert_array_equal(aec.observe(agent), obs[agent])
            aec.step(moves[agent])
        obs, rew, term, trunc, _ = par.step(moves)
        for agent in moves:  # par.agents is empty after the last step
            assert aec.rewards[agent] == rew[agent]
            assert (aec.terminations[agent], aec.truncations[agent]) == (term[agent], trunc[agent])
        paid += sum(abs(r) for r in rew.values())
    assert all(trunc.values()) and paid > 0  # the episode ran to its end, with rewards to compare


def test_parallel_env_infos_carry_every_reward_term() -> None:
    env = parallel_env()
    obs, _ = env.reset(seed=3)
    assert set(obs) == {f"uav_{i}" for i in range(5)} and obs["uav_0"].shape == (84,)
    _, rewards, _, _, infos = env.step({a: 5 for a in env.agents})
    for agent, info in infos.items():
        assert set(info["reward_terms"]) == set(REWARD_TERMS)
        assert abs(sum(info["reward_terms"].values()) - rewards[agent]) < 1e-4
    assert env.state().shape == (5 * 84,)


def test_parallel_env_matches_the_vector_env_world() -> None:
    """Same config, same seed: the adapter runs the very same world as the batched env."""
    pz = parallel_env()
    pz.reset(seed=11)
    vec = VectorEnv(1, seed=11)
    acts = np.random.default_rng(0).integers(0, 7, (30, 5))
    for a in acts:
        o_pz, r_pz, *_ = pz.step({f"uav_{i}": int(a[i]) for i in range(5)})
        o_v, r_v, *_ = vec.step(a[None])
        np.testing.assert_array_equal(np.stack([o_pz[f"uav_{i}"] for i in range(5)]), o_v[0])
        np.testing.assert_array_equal([r_pz[f"uav_{i}"] for i in range(5)], r_v[0])
