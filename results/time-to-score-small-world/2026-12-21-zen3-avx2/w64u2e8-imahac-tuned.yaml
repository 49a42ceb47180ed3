# w64u2-imahac-tuned.yaml with 8 worlds stepped at once instead of 4 (two of them flown by the
# scripted heuristic, the same share of demonstrations) and the same 2 gradient steps every 50
# env steps: one batched choice of moves per 8 env steps instead of 4 (choosing moves was a
# fifth of the training time, a few dozen tiny torch ops per call whatever the rows).
base: w64u2-imahac-tuned.yaml
train:
  n_envs: 8
  demo_envs: 2
