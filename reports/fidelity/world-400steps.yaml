# The default world with 400-step episodes (200 s), for the scripted-ferry run of the fidelity study
episode_steps: 400
