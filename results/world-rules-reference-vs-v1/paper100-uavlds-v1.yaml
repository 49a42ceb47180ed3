# The paper's own box counts (configs/world-paper.yaml: 100 + 100) under the uavlds-v1 rules.
world:
  rules: uavlds-v1
  max_small: 100
  max_big: 100
