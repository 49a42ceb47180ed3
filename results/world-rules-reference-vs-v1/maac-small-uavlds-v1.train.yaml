train:
  total_steps: 2000000
  n_envs: 4
  demo_envs: 1
  steps_per_update: 50
  buffer_size: 200000
  eval_every: 20000
  eval_episodes: 4
  checkpoint_every: 20000
algo:
  batch_size: 256
  num_updates: 4
  tau: 0.005
  reward_scale: 10.0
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
