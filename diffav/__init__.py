"""diffav: 360-degree textures, segmentations and clothing displacements of people in the UV space
of a body model, from a single photo, rendered with Mitsuba 3.

Importing diffav sets no Mitsuba variant and imports neither Mitsuba nor Anny: call
:func:`diffav.set_backend` (or :func:`diffav.render.backend.set_backend`) first.
"""

from diffav.errors import DiffavError

__version__ = "0.1.0"


def set_backend(*args, **kwargs):
    """Pick a Mitsuba variant. See :func:`diffav.render.backend.set_backend`."""
    from diffav.render.backend import set_backend as _set_backend

    return _set_backend(*args, **kwargs)


__all__ = ["DiffavError", "set_backend", "__version__"]
