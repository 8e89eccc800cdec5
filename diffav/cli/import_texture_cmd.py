"""``diffav import-texture``: :func:`diffav.cli.layout_cmd.import_main` (``diffav.cli.main``'s
MODULES table runs a module's ``main``)."""

from diffav.cli.layout_cmd import import_main as main

__all__ = ["main"]
