# v4.yaml with two demonstration worlds of the four (half the new transitions from the
# scripted heuristic). Written out in full (no base:) so that `uavlds eval --config` reads
# the same world.
train:
  total_steps: 60000
  n_envs: 4
  demo_envs: 2
  steps_per_update: 50
  buffer_size: 100000
  eval_every: 5000
  eval_episodes: 8
  checkpoint_every: 10000
algo:
  batch_size: 256
  num_updates: 4
  tau: 0.005
  reward_scale: 10.0
  critic_hidden: 64
  pol_hidden: 64
  sensor_hidden: 32
world:
  n_uavs: 2
  map_size: 5
  n_buildings: 0
  max_small: 3
  max_big: 0
  episode_steps: 100
  spawn_xy_u: 2.0
  spawn_z_min_u: 1.0
  spawn_z_max_u: 2.0
  rewards:
    travel_target: box
