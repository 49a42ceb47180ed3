# alpha0.1.yaml with one critic per agent (critics: 1): no clipped double-Q minimum, as MAAC's
# single critic.
base: base.yaml
masac: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, init_alpha: 0.1, alpha_lr: 0.0, critics: 1}
