# w64u2-imahac-tuned.yaml with one gradient step of batch 512 per update round instead of two
# of batch 256: the same transitions per round, half the steps. At these sizes an update step
# costs about as much in per-operation overhead as in arithmetic, so the round should cost
# about three quarters as much (more so with two threads, which a bigger product uses better).
base: ../2026-12-21-zen3-avx2/w64u2-imahac-tuned.yaml
algo:
  batch_size: 512
  num_updates: 1
