# w64u2-imahac-tuned.yaml with batches of 128 transitions instead of 256: half the FLOPs of
# an update step, which at these sizes is mostly per-operation overhead.
base: w64u2-imahac-tuned.yaml
algo:
  batch_size: 128
