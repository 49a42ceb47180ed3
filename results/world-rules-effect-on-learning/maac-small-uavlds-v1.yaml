# MAAC on the small world under the `uavlds-v1` rules (results/world-rules-effect-on-learning/):
# the small-world study's config (bundles/default.train.yaml's world and schedule; its
# imahac: readings do not act on MAAC) with only the world's rules set.
base: ../imahac-contributions-small-world/imahac-paper-small.yaml
world:
  rules: uavlds-v1
