# base.yaml with a fixed entropy temperature alpha = 0.1 (no tuning: alpha_lr 0), MAAC's
# reward_scale 10 on the same normalised rewards.
base: base.yaml
masac: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, init_alpha: 0.1, alpha_lr: 0.0}
