# h0.5.yaml with one critic per agent (critics: 1): no clipped double-Q minimum.
base: base.yaml
masac: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, target_entropy_scale: 0.5, critics: 1}
