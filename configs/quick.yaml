# A few minutes on a 2-core laptop: a small world (2 UAVs, small boxes only, short episodes)
# and a small network budget. For the demo and the tests; not for results.
train:
  total_steps: 40000
  n_envs: 4
  steps_per_update: 50
  buffer_size: 100000
  eval_every: 4000
  eval_episodes: 8
  checkpoint_every: 10000
algo:
  batch_size: 256
  num_updates: 4
  tau: 0.005
world:
  n_uavs: 2
  map_size: 7
  n_buildings: 1
  max_small: 3
  max_big: 0
  episode_steps: 200
  spawn_xy_u: 2.0
  box_spawn_height_u: 1.0      # boxes hang just above their hub: the travel reward leads to them
  spawn_z_min_u: 1.5
  spawn_z_max_u: 3.0
