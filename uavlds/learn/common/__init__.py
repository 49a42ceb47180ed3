"""What the learners share: stacked per-agent layers, replay, the trainer loop, logging."""
