# imahac-tuned.yaml of session 10 with TT-PER's importance-sampling correction at full strength
# (results/README.md, "Session 11"): the critic's loss weighted by (N P(i))^-1, normalised by the
# batch's largest weight, so that in expectation it is the squared error over the whole buffer,
# as under uniform replay. Since session 11 imahac-tuned.yaml itself has these two lines.
base: ../../configs/imahac-tuned.yaml
algo:
  importance_sampling: true
  is_beta: 1.0
