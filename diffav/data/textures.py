"""Moved: garment labels to :mod:`diffav.core.labels`, the procedural body texture to
:mod:`diffav.uv.textures`. Kept for old imports."""

from diffav.core.labels import GARMENT_LABELS  # noqa: F401  re-export
from diffav.uv.textures import garment_face_labels, procedural_body_texture  # noqa: F401  re-export
