# configs/imahac-tuned.yaml in fp32 (results/README.md, "Session 12"): session 12's CPU has no
# bf16 units, where bf16 is emulated and slower. Since then precision: auto picks fp32 there.
base: ../../configs/imahac-tuned.yaml
algo:
  precision: fp32
