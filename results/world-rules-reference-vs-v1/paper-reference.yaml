# The paper world (5 UAVs, 13 x 13, 3 buildings, 10 + 10 boxes, 1000 steps: the defaults, as
# configs/paper-tuned.yaml trains on it) under the reference rules.
world:
  rules: reference
  rewards: {travel_target: box}
