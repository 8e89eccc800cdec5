"""The completion layer: the three stages (texture, segmentation, displacement) as tensors in and
out, trained models on disk, their training loop, and their evaluation against baselines.

Imports nothing heavy: use the submodules (``diffav.completion.model``, ``.training``, ...).
"""
