# The world and schedule on which the learning tests' bars were measured (test_learning.py,
# baseline_helpers.py): configs/quick.yaml before it was tuned to learn under the reference
# rules, on the uavlds-v1 rules (walls cost -10 there). Each test sets its own budget.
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
  rules: uavlds-v1
  n_uavs: 2
  map_size: 7
  n_buildings: 1
  max_small: 3
  max_big: 0
  episode_steps: 200
  spawn_xy_u: 2.0
  box_spawn_height_u: 1.0
  spawn_z_min_u: 1.5
  spawn_z_max_u: 3.0
