# The paper's six algorithms on the SMALL world at a budget where more than two of them learn
# (results/six-algorithms-800k/README.md): 800k env steps per run, the sizes of
# configs/small-fast.yaml for every algorithm (64-wide networks; two gradient steps of batch
# 256 every 50 env steps for the off-policy learners), fp32 everywhere.
#   maac, imahac  configs/small-fast.yaml (IMAHAC with configs/imahac-tuned.yaml's readings)
#   masac         a fixed entropy temperature alpha = 0.1 (results/masac-small-world: with its
#                 tuned alpha MASAC does not deliver here; with 0.1 all three seeds reached half
#                 the heuristic's Score by 760k)
#   maddpg, ddpg  their own defaults otherwise (docs/baselines.md)
#   mappo         its defaults, 64-wide, and no demonstration world (an on-policy learner
#                 cannot learn from the heuristic's moves)
train:
  n_envs: 4
  demo_envs: 1
  steps_per_update: 50
  buffer_size: 200000
  eval_every: 20000
  eval_episodes: 4
  checkpoint_every: 20000
world:
  rules: uavlds-v1
  n_uavs: 5
  map_size: 9
  n_buildings: 1
  max_small: 6
  max_big: 0
  episode_steps: 300
  box_spawn_height_u: 1.0
  spawn_xy_u: 2.0
  spawn_z_min_u: 1.5
  spawn_z_max_u: 3.0
maac:
  {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, tau: 0.005, reward_scale: 10.0, precision: fp32}
imahac:
  batch_size: 256
  num_updates: 2
  critic_hidden: 64
  pol_hidden: 64
  tau: 0.005
  reward_scale: 10.0
  precision: fp32
  importance_sampling: true
  is_beta: 1.0
  pre_ln_at: attention
  fusion_skip: true
  tt_per_td: abs
  tt_per_floor: 1.0
  dissim_shared_grad: false
masac: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, init_alpha: 0.1, alpha_lr: 0.0}
maddpg: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64}
ddpg: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64}
mappo:
  critic_hidden: 64
  pol_hidden: 64
  train: {demo_envs: 0}
