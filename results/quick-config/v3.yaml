# v2.yaml with the paper's travel target: a free UAV is paid for approaching the nearer
# waiting box, not the nearer hub (this world has no big boxes, so the big hub stays empty
# and the hub target can lead a UAV to it)
base: v2.yaml
world:
  rewards:
    travel_target: box
