"""User-facing errors. The CLI prints their message on one line and exits non-zero."""


class DiffavError(Exception):
    """A problem the user can fix (bad input file, bad option, missing dependency).

    The message names the problem and, where there is one, the file.
    """


class InputError(DiffavError, ValueError):
    """A file or value given by the user is missing, unreadable or out of range."""


class BackendError(DiffavError, RuntimeError):
    """No usable Mitsuba variant or LLVM library."""


class MissingDependencyError(DiffavError, ImportError):
    """An optional package is needed for this feature."""


def require(module: str, extra: str, feature: str, package: str | None = None):
    """Import an optional module, or fail with the pip command that provides it.

    ``package`` is the PyPI name when it differs from the module's (imageio-ffmpeg).
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{feature} needs the '{package or module}' package: pip install 'diffav[{extra}]' ({exc})"
        ) from None
