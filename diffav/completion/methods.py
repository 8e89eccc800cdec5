"""The names of the non-learnt completions (no torch, no OpenCV), so that the command line can
offer them as choices without importing :mod:`diffav.completion.baselines` (about 6 s cold).

The names the command line, the eval and the reports use; ``mean-part`` is accepted for
``mean_part`` (:func:`diffav.completion.baselines.completion_name`).
"""

from __future__ import annotations

BASELINE_COMPLETIONS: tuple[str, ...] = ("telea", "mirror", "mean_part", "prior")
