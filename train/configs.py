"""The named training presets; they live in :mod:`diffav.completion.presets` (package code, so
``diffav train`` finds them in an installed wheel). Edit them there."""

from diffav.completion.presets import PRESETS, preset  # noqa: F401  (re-export)
