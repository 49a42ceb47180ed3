# How bundles/default was trained: IMAHAC on the DEFAULT world (every world field at its
# default: 5 UAVs, 13x13 map, 3 buildings, 10 small + 10 big boxes, 1000-step episodes),
# on a budget of about half an hour: 240k env steps, 9,600 updates of batch 1024, one CPU
# thread (a 2-core machine shared with other jobs).
# Reproduce: uavlds train --algo imahac --config bundles/default.train.yaml --seed 0 \
#              --steps 240000 --threads 1 --out runs/default-bundle
#            uavlds export --checkpoint runs/default-bundle --out bundles/default --force
# A short schedule, far from the paper's 20M steps: more parallel worlds and updates per
# env step than configs/paper.yaml, to learn what it can in the budget.
train:
  total_steps: 240000
  n_envs: 8
  steps_per_update: 100
  buffer_size: 100000
  eval_every: 40000
  eval_episodes: 2
  checkpoint_every: 40000
algo:
  batch_size: 1024
  num_updates: 4
  tau: 0.005
world: {}
