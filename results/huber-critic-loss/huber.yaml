# configs/imahac-tuned.yaml without the importance-sampling correction, with a Huber critic
# loss (LAP's pairing for its max(|delta|, 1) priorities): the config of the two runs here.
base: ../imahac-vs-maac-paper-world/imahac-tuned-no_is.yaml
algo:
  critic_loss: huber
world:
  rules: uavlds-v1  # the rules these runs were trained on (docs/environment.md)
