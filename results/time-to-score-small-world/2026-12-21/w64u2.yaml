# bundles/default.train.yaml with {'critic_hidden': 64, 'pol_hidden': 64, 'num_updates': 2} {}
algo:
  batch_size: 256
  num_updates: 2
  reward_scale: 10.0
  tau: 0.005
  critic_hidden: 64
  pol_hidden: 64
train:
  buffer_size: 200000
  checkpoint_every: 20000
  demo_envs: 1
  eval_episodes: 4
  eval_every: 20000
  n_envs: 4
  steps_per_update: 50
  total_steps: 2000000
world:
  box_spawn_height_u: 1.0
  episode_steps: 300
  map_size: 9
  max_big: 0
  max_small: 6
  n_buildings: 1
  n_uavs: 5
  rules: uavlds-v1
  spawn_xy_u: 2.0
  spawn_z_max_u: 3.0
  spawn_z_min_u: 1.5
