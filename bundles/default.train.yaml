# How bundles/default was trained: MAAC (--algo maac) on a SMALL 5-UAV world (below:
# 9 x 9 map, 1 building, 6 small boxes hanging 1 u above their hub, 300-step episodes), so
# that the shipped policy learns to deliver within a budget of under an hour on one CPU
# thread (MAAC learned 4x the deliveries of IMAHAC here: results/entropy-and-update-ratio/).
# The paper world (configs/paper.yaml, 20M steps) is out of that budget; see
# results/README.md for where our paper-world runs stand.
# Differences from the reference MAAC schedule, all ours and documented in docs/learning.md:
#   train.demo_envs 1   one world in four is flown by the scripted heuristic (demonstrations)
#   algo.reward_scale 10 entropy weight 0.1 instead of 0.01 (keeps the policies exploring)
# The bundle is exported with --sample (manifest action_selection: sample): it flies moves
# drawn from the policy, the stochastic policy the learner optimises; its greedy moves lag
# far behind (docs/export.md, "The shipped bundle").
# Reproduce:
#   uavlds train --algo maac --config bundles/default.train.yaml --seed 0 --threads 1 \
#     --steps 300000 --out runs/default-bundle
#   uavlds export --checkpoint runs/default-bundle --out bundles/default --fp16 --sample --force \
#     --note "uavlds train --algo maac --config bundles/default.train.yaml --seed 0 --threads 1 --steps 300000"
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
  rules: uavlds-v1   # the rules it was trained on (the default is now reference: docs/environment.md)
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
