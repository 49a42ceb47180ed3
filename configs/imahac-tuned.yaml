# IMAHAC on the paper world (configs/paper-tuned.yaml) with the readings of its switches that
# learned best in our runs (results/imahac-tuned-readings/, results/is-correction/). Use with --algo imahac; all four
# switches stay on. What differs from the paper's and the issue's readings, and why
# (docs/learning.md, "IMAHAC: four switches on MAAC"):
#
#   pre_ln_at: attention   the LayerNorms on the encodings that enter the attention (the Pre-LN
#       transformer's place) instead of between the Q head's FC1 and FC2, which cut MAAC's
#       deliveries by about 3x at 100k-150k steps.
#   fusion_skip: true      the fusion actor's FC1 also sees the normalised observation: without
#       it no unit combines two sensor groups before FC1 (MAAC + fusion actor: 1.8 -> 3.6 at
#       150k-200k steps, MAAC's range).
#   tt_per_td: abs, tt_per_floor: 1.0   priorities max(|δ|, 1) (LAP) instead of δ²: with δ² the
#       critic overestimates and the policies' entropy falls early.
#   dissim_shared_grad: false   the state encoders' gradients are not scaled by 1/N (as in
#       MAAC): the dissimilarity layer's weights are ~all 0, so only agent j's own loss reaches
#       SE_j, and the 1/N made the critic's L2 weight decay 5x stronger on them. It raised
#       IMAHAC's Score by 60-75 % at 100k-300k steps (two seeds each).
#   importance_sampling: true, is_beta: 1.0   the critic's loss weighted by TT-PER's full
#       importance-sampling correction (n P(i))^-1, so that in expectation it is uniform
#       replay's squared error. Without it a slot with a large |δ| is replayed |δ|^0.6 times
#       as often and weighs that much more, and the critic diverged in every seed that
#       stalled or forgot what it had learned (4 of 8 runs); with it the two seeds that had
#       stalled learned as the best ones did (results/is-correction/; the six seeds of
#       results/imahac-vs-maac-paper-world/ are of this file without these two lines).
#
# The dissimilarity layer keeps eq. 2 (its cosine over the state embeddings).
base: paper-tuned.yaml
algo:
  importance_sampling: true
  is_beta: 1.0
  pre_ln_at: attention
  fusion_skip: true
  tt_per_td: abs
  tt_per_floor: 1.0
  dissim_shared_grad: false
