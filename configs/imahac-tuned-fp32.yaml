# configs/imahac-tuned.yaml with fp32 matmuls, forced. `algo.precision: auto` (the default)
# already picks fp32 on a CPU without native bfloat16 (no AVX512-BF16 or AMX), where bf16 is
# emulated and slower; this file makes the choice explicit, so that a run is the same on any
# CPU. Seeds 0 and 2 of results/is-correction/ were trained with it on an Ice Lake.
base: imahac-tuned.yaml
algo:
  precision: fp32
