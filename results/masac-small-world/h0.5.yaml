# base.yaml with the entropy target H̄ = 0.5 log 7 (the default is 0.3).
base: base.yaml
masac: {batch_size: 256, num_updates: 2, critic_hidden: 64, pol_hidden: 64, target_entropy_scale: 0.5}
