"""Body models in UV space. Anny is the default; SMPL is in :mod:`diffav.body.smpl` (optional)."""

from diffav.body.base import COCO17_NAMES, PART_NAMES, BodyModel, BodyOutput

__all__ = ["BodyModel", "BodyOutput", "PART_NAMES", "COCO17_NAMES", "AnnyBody", "default_body"]


def __getattr__(name):  # Anny imports warp; load it only when asked for
    if name in ("AnnyBody", "default_body"):
        from diffav.body import anny_body

        return getattr(anny_body, name)
    raise AttributeError(name)
