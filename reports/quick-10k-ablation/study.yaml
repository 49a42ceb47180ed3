# The study published in this directory: configs/quick.yaml's world and schedule (2 UAVs,
# small boxes only, 200-step episodes), IMAHAC with each switch off in turn, 10k env steps.
# Run with:  uavlds compare --config reports/quick-10k-ablation/study.yaml --ablation --seeds 2 --budget 10000 \
#              --out reports/quick-10k-ablation --workers 2
train:
  n_envs: 4
  steps_per_update: 50
  buffer_size: 100000
  eval_every: 2000
  eval_episodes: 8
  checkpoint_every: 5000
world:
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
# Per-algorithm sections: Table 2 values are the defaults (hidden 128, gamma 0.99, learning
# rates 0.01 for DDPG/MADDPG and 0.001 for the rest); batch size and update rounds follow
# configs/quick.yaml for every off-policy learner.
imahac: {batch_size: 256, num_updates: 4, tau: 0.005}
maac: {batch_size: 256, num_updates: 4, tau: 0.005}
masac: {batch_size: 256, num_updates: 4}
maddpg: {batch_size: 256, num_updates: 4}
ddpg: {batch_size: 256, num_updates: 4}
mappo: {batch_size: 256, rollout_steps: 400, update_epochs: 10}
