algo:
  batch_size: 256
  num_updates: 4
  tau: 0.005
train:
  buffer_size: 100000
  checkpoint_every: 10000
  eval_episodes: 8
  eval_every: 4000
  n_envs: 4
  steps_per_update: 50
  total_steps: 100000
world:
  rules: uavlds-v1  # the rules these runs were trained on (docs/environment.md)
  box_spawn_height_u: 1.0
  episode_steps: 200
  map_size: 7
  max_big: 0
  max_small: 3
  n_buildings: 0
  n_uavs: 2
  spawn_xy_u: 2.0
  spawn_z_max_u: 3.0
  spawn_z_min_u: 1.5
