base: ../configs/imahac-tuned.yaml
algo:
  precision: fp32
