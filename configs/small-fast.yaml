# The quickest way we measured to a policy that delivers on the small 5-UAV world of
# bundles/default.train.yaml (9 x 9 map, 1 building, 6 small boxes, 300-step episodes,
# uavlds-v1 rules): that config with 64-wide networks and two gradient steps per update
# round instead of four, plus, for --algo imahac, configs/imahac-tuned.yaml's readings of
# IMAHAC's switches (with the paper's readings IMAHAC did not learn this world in 460k steps).
# On 2 cores of an AMD EPYC Zen 3 (AVX2, no AVX-512, fp32), 2 torch threads, nothing else
# running, `uavlds bench time-to-score` reached half the heuristic's sampled Score in
# 3.3-4.1 minutes of training with MAAC (3 seeds, 170k-250k env steps) and 5.3-7.4 with
# IMAHAC (260k-350k): results/time-to-score-small-world/2026-12-21-zen3-avx2/.
#   uavlds bench time-to-score --algo maac --config configs/small-fast.yaml --threads 2
#   uavlds train --algo imahac --config configs/small-fast.yaml --steps 400000 --out runs/small_imahac
base: ../bundles/default.train.yaml
algo:
  critic_hidden: 64
  pol_hidden: 64
  num_updates: 2
imahac:
  importance_sampling: true
  is_beta: 1.0
  pre_ln_at: attention
  fusion_skip: true
  tt_per_td: abs
  tt_per_floor: 1.0
  dissim_shared_grad: false
