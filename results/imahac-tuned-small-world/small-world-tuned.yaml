# IMAHAC with configs/imahac-tuned.yaml's readings against MAAC on the SMALL world
# (results/imahac-tuned-small-world/README.md): the world, schedule and budget of
# results/six-algorithms-small-world/small-world.yaml (bundles/default.train.yaml's:
# 4 gradient steps of batch 256 every 50 env steps, 128-wide networks, reward_scale 10),
# both learners in fp32 (this study's CPU has no bf16 units; the earlier studies' MAAC and
# IMAHAC runs trained in bf16 on one that has).
#   maac    the small-world MAAC of bundles/default
#   imahac  all four switches, with the readings under which IMAHAC learned the paper world:
#           LayerNorms at the attention's inputs, LAP's max(|δ|, 1) priorities with the full
#           importance-sampling correction, the fusion actor's skip, unscaled state-encoder
#           gradients (configs/imahac-tuned.yaml says why each)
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
algo: {batch_size: 256, num_updates: 4, tau: 0.005, reward_scale: 10.0, precision: fp32}
imahac:
  importance_sampling: true
  is_beta: 1.0
  pre_ln_at: attention
  fusion_skip: true
  tt_per_td: abs
  tt_per_floor: 1.0
  dissim_shared_grad: false
