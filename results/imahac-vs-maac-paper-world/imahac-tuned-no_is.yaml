# configs/imahac-tuned.yaml without TT-PER's importance-sampling correction (its defaults:
# off, beta 0.4): the config of the six IMAHAC seeds here (results/is-correction/ has the
# same seeds with the correction, which configs/imahac-tuned.yaml now has).
base: ../../configs/imahac-tuned.yaml
algo:
  importance_sampling: false
  is_beta: 0.4
world:
  rules: uavlds-v1  # the rules these runs were trained on (docs/environment.md)
