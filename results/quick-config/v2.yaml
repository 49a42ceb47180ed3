# configs/quick.yaml, aggressive: no building, one demonstration world in four, entropy weight 0.1,
# 64-wide networks (a quarter of the update cost of 128)
base: ../../configs/quick.yaml
train:
  total_steps: 60000
  demo_envs: 1
algo:
  reward_scale: 10.0
  critic_hidden: 64
  pol_hidden: 64
  sensor_hidden: 32
world:
  n_buildings: 0
