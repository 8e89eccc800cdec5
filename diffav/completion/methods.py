"""The names of the completions (no torch, no OpenCV), so that the command line can offer them
as choices without importing :mod:`diffav.completion.baselines` (about 6 s cold) or the networks.

The names the command line, the eval and the reports use; ``mean-part`` is accepted for
``mean_part`` (:func:`diffav.completion.baselines.completion_name`).
"""

from __future__ import annotations

# The completions that run the networks: as they are, or held to the structural prior
# (:mod:`diffav.completion.guided`); the rest are the baselines of :mod:`diffav.completion.baselines`.
LEARNT_COMPLETIONS: tuple[str, ...] = ("model", "guided", "learned")
BASELINE_COMPLETIONS: tuple[str, ...] = ("telea", "mirror", "mean_part", "prior")
