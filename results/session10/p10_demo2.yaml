# imahac-tuned.yaml with two demonstration worlds in four (results/README.md, "Session 10")
base: ../../configs/imahac-tuned.yaml
train:
  demo_envs: 2
algo:  # imahac-tuned.yaml as it was then: session 11 added the importance-sampling correction
  importance_sampling: false
  is_beta: 0.4
