# IMAHAC as the paper describes it, with the readings under which each of its contributions
# acts (docs/learning.md, "IMAHAC: four switches on MAAC"), on paper.yaml's world and schedule.
# The choices sit in an `imahac:` section, so one file serves a comparison: with --algo maac
# (or in `uavlds compare`) MAAC trains on exactly paper.yaml, IMAHAC on paper.yaml plus these.
#
#   --algo imahac             the four switches on: fusion actor (eq. 1), dissimilarity layer
#       (eq. 2), Pre-LN between the Q head's FC1 and FC2 (§4.4, the head placement: the
#       paper's words), TT-PER (eqs. 3-4) with δ² priorities, K 0.95, σ 0.6, ε 1e-4 and no
#       importance sampling (the paper has none). No fusion skip, no LAP: not in the paper.
#   dissim_cos_of: pre_activation   eq. 2's cosine of the state encoder's output before its
#       LeakyReLU. After it (the default) two embeddings almost never point apart and every
#       weight is 0, so DV_i is a constant; before it about half the pairs of random inputs
#       have a weight (bench learn), 5-20 % in the quick world's critics and 4-5 % in the
#       small world's (results/imahac-contributions-small-world/): few, but not none.
#       The paper does not say which; this is the one under which the layer does something.
#   head_dissim_reg: 0.01     l.143's regulariser: the critic loss rewards the cosine distance
#       between the attention heads' outputs. The paper gives no weight; 0.01 is ours, large
#       enough to move the heads apart (losses/head_dissim) and a few % of the critic loss.
#   tt_per_time: age          T_i from the slot's age relative to the buffer (newest T = 1, the
#       paper's initial T; oldest T ~ 0), so old samples get lower priorities throughout the
#       run, the purpose l.167-171 states. With T fixed at write time (the default) the factor
#       is >= 0.98 after 4,000 steps and TT-PER is PER.
#   shared_state_encoder: true   l.135: "the state encoder is shared among all agents".
#
# Kept as paper.yaml has them (declared in docs/learning.md): δ from the target critic (the
# loss's TD error, where l.171 writes Q^ψ), keys and values from the state-action embeddings,
# 20,000 episodes of 1000 steps, the reference's big-box rewards (the first UAV gets +10 when
# it attaches and +10 again when the second one does; the paper's text gives +10 once:
# `world: {rewards: {big_second_attach_first: 0}}` for that, for every algorithm alike).
base: paper.yaml
imahac:
  dissim_cos_of: pre_activation
  head_dissim_reg: 0.01
  tt_per_time: age
  tt_per_time_scale: 1.0
  shared_state_encoder: true
