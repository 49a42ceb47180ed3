# MASAC on the small world with the schedule of configs/small-fast.yaml (64-wide networks,
# two gradient steps of batch 256 every 50 env steps, one demonstration world in four):
# the paper's defaults otherwise (docs/baselines.md).
base: ../six-algorithms-small-world/small-world.yaml
masac: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64}
