"""Moved to :mod:`diffav.render.lighting` (lights and backgrounds are render vocabulary, and
writing them into a scene is the renderer's business). Kept for old imports."""

from diffav.render.lighting import (  # noqa: F401  re-export
    LUMA,
    Appearance,
    apply_appearance,
    background_image,
    kelvin_to_rgb,
    neutral_appearance,
    random_appearance,
    smooth_noise,
)
