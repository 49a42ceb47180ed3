# The paper's Table 2 and the reference MAAC schedule (docs/learning.md, "Schedule").
# Use with --algo imahac or --algo maac: the algorithm's switches come from --algo.
train:
  total_steps: 20000000        # 20,000 episodes of 1000 steps (paper Fig. 5/6)
  n_envs: 4                    # parallel worlds; steps count over all of them, like the reference's 12 rollout threads
  steps_per_update: 250        # Table 2: steps per update
  buffer_size: 1000000         # Table 2: buffer length
  eval_every: 50000
  eval_episodes: 5
  checkpoint_every: 50000
  buffer_obs_dtype: float16    # halves a full buffer (3.4 GB -> 1.7 GB); docs/learning.md
algo:
  batch_size: 1024             # Table 2
  num_updates: 1               # one update round (critic, policies, targets) per 250 steps
  critic_hidden: 128
  pol_hidden: 128              # Table 2: policy hidden dimension
  attend_heads: 4              # Table 2
  q_lr: 0.001                  # Table 2
  pi_lr: 0.001                 # Table 2
  gamma: 0.99                  # Table 2
  tau: 0.001                   # reference main.py
  reward_scale: 100.0          # reference main.py
world:
  n_uavs: 5                    # Table 2
  n_buildings: 3               # Table 2
  max_small: 10                # Table 2 has 100; the default world has 10 (docs/learning.md)
  max_big: 10
  episode_steps: 1000           # our reading of Table 2's "Number of episodes 1000" (the paper gives no length; docs/learning.md)
