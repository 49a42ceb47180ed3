# The paper world (5 UAVs, 13 x 13, 3 buildings, 10 + 10 boxes, 1000 steps: the defaults, as
# configs/paper-tuned.yaml trains on it) under the uavlds-v1 rules.
world:
  rules: uavlds-v1
  rewards: {travel_target: box}
