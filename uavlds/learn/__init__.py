"""Learners for UAV-LDS: MAAC, IMAHAC (and the paper's baselines), the shared trainer.

The only package of the project that imports torch. Algorithms are looked up by name in
:mod:`uavlds.learn.registry`; the trainer, replay buffers and checkpoints they share live in
:mod:`uavlds.learn.common`. See ``docs/learning.md``.
"""
