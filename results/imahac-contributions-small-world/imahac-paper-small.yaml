# IMAHAC's contributions against MAAC on the SMALL world (results/imahac-contributions-small-world/):
# bundles/default.train.yaml's world and schedule, where MAAC reaches about half of the
# heuristic's Score in ~140k env steps, plus configs/imahac-paper.yaml's `imahac:` readings
# (the four switches act: pre-activation dissimilarity cosine, l.143's head-dissimilarity
# regulariser, TT-PER's time term from the slot's age, the shared state encoder).
# With --algo maac (or in `uavlds compare`) MAAC trains exactly the small-world MAAC; IMAHAC
# trains that plus these readings, so the two differ only in what IMAHAC adds.
# World rules: uavlds-v1, inherited from the bundle's config, on purpose: they are the rules
# under which MAAC is known to learn this world within the budget (~150k steps); under the
# reference rules (the default) no learner has been trained on this world yet.
# Reproduce: results/imahac-contributions-small-world/README.md.
base: ../../bundles/default.train.yaml
imahac:
  dissim_cos_of: pre_activation
  head_dissim_reg: 0.01
  tt_per_time: age
  tt_per_time_scale: 1.0
  shared_state_encoder: true
