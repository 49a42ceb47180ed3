# imahac-tuned.yaml with two demonstration worlds in four (results/README.md, "Session 10")
base: ../../configs/imahac-tuned.yaml
train:
  demo_envs: 2
