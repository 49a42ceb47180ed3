# The paper's own box counts (configs/world-paper.yaml: 100 + 100) under the reference rules.
world:
  rules: reference
  max_small: 100
  max_big: 100
