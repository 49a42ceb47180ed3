# w64u2 (64-wide networks, two gradient steps per round, the small world of
# bundles/default.train.yaml) with configs/imahac-tuned.yaml's readings of IMAHAC's switches
# for --algo imahac: LayerNorms at the attention's inputs instead of inside the Q head, LAP's
# max(|δ|, 1) priorities with the full importance-sampling correction, the fusion actor's
# skip, unscaled state-encoder gradients. --algo maac trains w64u2's MAAC unchanged.
base: ../2026-12-21/w64u2.yaml
imahac:
  importance_sampling: true
  is_beta: 1.0
  pre_ln_at: attention
  fusion_skip: true
  tt_per_td: abs
  tt_per_floor: 1.0
  dissim_shared_grad: false
