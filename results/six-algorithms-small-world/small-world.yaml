# The paper's six algorithms on the SMALL world (results/six-algorithms-small-world/README.md):
# bundles/default.train.yaml's world and schedule, where MAAC reaches about half of the
# scripted heuristic's Score in ~150k env steps. One section per algorithm:
#   maac, imahac  exactly the runs of results/imahac-contributions-small-world (the small-world
#                 MAAC of bundles/default; IMAHAC with configs/imahac-paper.yaml's readings),
#                 which trained in bf16 (precision: auto on a CPU with AVX512-BF16): kept so
#                 that those six runs are reused, not retrained (on a CPU without bf16 units
#                 bf16 is emulated and slow: set fp32 there for a fresh study)
#   masac, maddpg, ddpg  the same replay schedule (4 gradient steps of batch 256 every 50 env
#                 steps), their own defaults otherwise (docs/baselines.md)
#   mappo         its defaults, and no demonstration world: an on-policy learner cannot learn
#                 from the heuristic's moves, so its fourth world is flown by its policy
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
maac: {batch_size: 256, num_updates: 4, tau: 0.005, reward_scale: 10.0, precision: bf16}
imahac:
  batch_size: 256
  num_updates: 4
  tau: 0.005
  reward_scale: 10.0
  precision: bf16
  dissim_cos_of: pre_activation
  head_dissim_reg: 0.01
  tt_per_time: age
  tt_per_time_scale: 1.0
  shared_state_encoder: true
masac: {batch_size: 256, num_updates: 4}
maddpg: {batch_size: 256, num_updates: 4}
ddpg: {batch_size: 256, num_updates: 4}
mappo:
  train: {demo_envs: 0}
