# configs/imahac-tuned.yaml without the importance-sampling correction, with two
# demonstration worlds in four (train.demo_envs: 2): the config of the runs here.
base: ../imahac-vs-maac-paper-world/imahac-tuned-no_is.yaml
train:
  demo_envs: 2
world:
  rules: uavlds-v1  # the rules these runs were trained on (docs/environment.md)
