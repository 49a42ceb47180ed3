# 5-7 minutes of one CPU core with MAAC (`uavlds train --algo maac`, one torch thread): a
# small world (2 UAVs on a 5 x 5 map, no building, 3 small boxes, 100-step episodes, UAVs
# spawning low) where one world in four is flown by the scripted heuristic (train.demo_envs)
# and the entropy weight is 0.1 (reward_scale 10). Its deliveries take off between 60k and
# 100k steps. For the demo and first runs; not for results. How it was chosen, and what it
# ships on 3 seeds: results/quick-config/.
train:
  total_steps: 100000
  n_envs: 4
  demo_envs: 1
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
    travel_target: box   # the nearer waiting box: the big hub stays empty in this world
