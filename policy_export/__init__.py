"""policy_export: training checkpoints -> verified ONNX policy bundles, and their torch-free loader.

``policy_export.bundle`` (numpy + onnxruntime) loads and verifies bundles, for onboard
processes; ``policy_export.export`` (torch) writes them; ``policy_export.cli`` adds
``uavlds export``, ``uavlds bundle verify|info`` and ``uavlds bench policy``. See docs/export.md.
Nothing is imported here, so that ``import policy_export.bundle`` stays light.
"""
