# The paper's world (configs/paper.yaml) on a schedule under which the learners deliver within
# a few hours of a CPU (results/paper-world-dense-schedule/). Use with --algo imahac or --algo maac.
# What differs from paper.yaml, and what each did in our runs:
#
#   the small world's schedule   4 update rounds of batch 256 every 50 env steps (80 rounds per
#       1000 steps instead of Table 2's 4 of batch 1024), tau 0.005, and one world in four
#       flown by the scripted heuristic (train.demo_envs: demonstrations in the replay). The
#       same as bundles/default.train.yaml.
#   algo.reward_scale: 10        entropy weight 0.1 instead of the reference's 0.01: with 0.01
#       the policies' entropy collapses to ~0.3 nats before they find a delivery.
#   world.rewards.travel_target: box   the paper's reading of the travel reward ("before
#       pickup, the target is the nearest package") instead of the reference code's nearest
#       hub, 5 u below the box. A control run with the hub target learned as fast over its
#       first 150k steps: it is not what made this config learn.
#   train.buffer_size: 500000   half Table 2's 10^6 (a full buffer takes 0.85 GB in float16
#       instead of 1.7 GB). It came with the schedule; no run here compares it with 10^6;
#       the 50 paper-world runs of this schedule in results/ trained with it (6 earlier ones
#       of results/entropy-and-update-ratio and paper-world-dense-schedule with 200000).
#   train.eval_every: 100000, eval_episodes: 4   paper.yaml evaluates 5 episodes every 50k steps.
#   world.rules: uavlds-v1       the rules every paper-world run of results/ learned on. Under the
#       default rules (the reference's, docs/environment.md) MAAC and IMAHAC of this config
#       scored at most 0.16 and 0.29 per training episode in any 100k-step window through 500k
#       and 396k env steps, where MAAC under these scored 4.2-4.5 at 200k-300k and 5.1-6.5 at
#       300k-500k (results/time-to-score-paper-world/).
#
# Everything else is paper.yaml's: 5 UAVs, 3 buildings, 10 + 10 boxes, 1000-step episodes,
# the networks' sizes, learning rates, gamma, float16 replay, checkpoints every 50k steps.
train:
  total_steps: 20000000
  n_envs: 4
  demo_envs: 1
  steps_per_update: 50
  buffer_size: 500000
  eval_every: 100000
  eval_episodes: 4
  checkpoint_every: 50000
  buffer_obs_dtype: float16
algo:
  batch_size: 256
  num_updates: 4
  tau: 0.005
  reward_scale: 10.0
world:
  rules: uavlds-v1
  n_uavs: 5
  n_buildings: 3
  max_small: 10
  max_big: 10
  episode_steps: 1000
  rewards: {travel_target: box}
