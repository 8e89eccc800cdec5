"""Rendering with Mitsuba 3 and Dr.Jit.

Nothing here imports Mitsuba at import time; :func:`set_backend` picks the variant.
"""

from diffav.render.backend import Backend, current_backend, ensure_backend, set_backend

__all__ = ["Backend", "current_backend", "ensure_backend", "set_backend"]
