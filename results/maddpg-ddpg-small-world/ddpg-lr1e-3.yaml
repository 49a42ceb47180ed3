# ddpg on the small world with configs/small-fast.yaml's learner sizes (64-wide, two gradient
# steps of batch 256 every 50 env steps) and learning rates of 0.001 for actor and critic
# instead of Table 2's 0.01 (DDPG's learning test needed 0.001: docs/baselines.md).
base: ../six-algorithms-small-world/small-world.yaml
ddpg: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, pi_lr: 0.001, q_lr: 0.001}
