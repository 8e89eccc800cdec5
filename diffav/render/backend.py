"""Explicit choice of the Mitsuba variant, and discovery of libLLVM for Dr.Jit's CPU backend.

Dr.Jit 1.5 aborts the whole process (no Python exception) when it JIT-compiles with LLVM 15 on
AVX-512 CPUs, so an LLVM older than 16 is never handed to it: we look for a newer one ourselves
and point ``DRJIT_LIBLLVM_PATH`` at it before Dr.Jit is first imported.
"""

from __future__ import annotations

import glob
import logging
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from diffav.errors import BackendError

log = logging.getLogger(__name__)

MIN_LLVM = 16
DEFAULT_PREFERENCE = ("cuda_ad_rgb", "llvm_ad_rgb")
LLVM_SEARCH_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)
INSTALL_HINT = (
    "install LLVM >= 16 (Debian/Ubuntu: apt-get install libllvm19) "
    "or set DRJIT_LIBLLVM_PATH to its libLLVM shared library"
)


@dataclass(frozen=True)
class Backend:
    """The active Mitsuba variant.

    Attributes:
        variant: Mitsuba variant name, e.g. ``"llvm_ad_rgb"``.
        device: ``"cuda"``, ``"llvm"`` (CPU, vectorised) or ``"scalar"``.
        differentiable: whether gradients can flow through renders.
        llvm_path: the libLLVM in use, or None.
    """

    variant: str
    device: str
    differentiable: bool
    llvm_path: str | None


_current: Backend | None = None


def llvm_version(path: str | os.PathLike) -> int | None:
    """Major LLVM version read from a library file name (``libLLVM-19.so``, ``libLLVM.so.19.1``)."""
    name = Path(path).name
    m = re.match(r"libLLVM[-.]?(?:so\.)?(\d+)", name) or re.search(r"(\d+)", name)
    return int(m.group(1)) if m else None


def find_libllvm(min_version: int = MIN_LLVM, search_globs=LLVM_SEARCH_GLOBS) -> str | None:
    """Newest libLLVM of at least ``min_version`` on this machine, or None.

    ``DRJIT_LIBLLVM_PATH`` wins when set; it must name an existing file.
    """
    override = os.environ.get("DRJIT_LIBLLVM_PATH")
    if override:
        if not Path(override).is_file():
            raise BackendError(f"DRJIT_LIBLLVM_PATH={override} does not exist; {INSTALL_HINT}")
        return override
    found: list[tuple[int, str]] = []
    for pattern in search_globs:
        for path in glob.glob(pattern):
            ver = llvm_version(path)
            if ver is not None and ver >= min_version and os.path.isfile(path):
                found.append((ver, path))
    if not found:
        return None
    # Prefer the newest version; among equal versions the shortest (canonical) name.
    found.sort(key=lambda vp: (-vp[0], len(vp[1])))
    return found[0][1]


def _variant_device(variant: str) -> str:
    return variant.split("_", 1)[0]


def set_backend(
    preference: tuple[str, ...] | list[str] | str = DEFAULT_PREFERENCE,
    allow_scalar: bool = False,
) -> Backend:
    """Select the first Mitsuba variant of ``preference`` that works here.

    Args:
        preference: variant names in order of preference; a single name is accepted.
        allow_scalar: fall back on ``scalar_rgb`` (no gradients, no vectorisation) when no
            ``*_ad_*`` variant works. Only for renders that need no gradients.

    Returns:
        The :class:`Backend` now in force.

    Raises:
        BackendError: one line that says what to install when nothing usable is found.
    """
    global _current
    if isinstance(preference, str):
        preference = (preference,)
    candidates = list(preference) + (["scalar_rgb"] if allow_scalar else [])

    llvm_path = None
    if any(_variant_device(v) == "llvm" for v in candidates):
        llvm_path = find_libllvm()
        if llvm_path is not None:
            if "drjit" in sys.modules and os.environ.get("DRJIT_LIBLLVM_PATH") != llvm_path:
                log.debug("drjit already imported; DRJIT_LIBLLVM_PATH may be ignored")
            os.environ["DRJIT_LIBLLVM_PATH"] = llvm_path
        else:
            # Never let Dr.Jit find an old LLVM on its own: it aborts the process at compile time.
            candidates = [v for v in candidates if _variant_device(v) != "llvm"]
            if not candidates:
                raise BackendError(f"no usable LLVM >= {MIN_LLVM} found for Mitsuba's CPU variants; {INSTALL_HINT}")

    try:
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - mitsuba is a core dependency
        raise BackendError(f"mitsuba is not installed: pip install mitsuba==3.9.1 ({exc})") from None

    errors = []
    for variant in candidates:
        if variant not in mi.variants():
            errors.append(f"{variant}: not in this Mitsuba build")
            continue
        try:
            mi.set_variant(variant)
            if _variant_device(variant) == "cuda":
                import drjit as dr

                if not dr.has_backend(dr.JitBackend.CUDA):
                    raise RuntimeError("no CUDA device")
            elif _variant_device(variant) == "llvm":
                import drjit as dr

                if not dr.has_backend(dr.JitBackend.LLVM):
                    raise RuntimeError(f"Dr.Jit could not load {llvm_path}")
        except Exception as exc:  # Mitsuba raises ImportError/RuntimeError depending on the cause
            errors.append(f"{variant}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            continue
        _current = Backend(
            variant=variant,
            device=_variant_device(variant),
            differentiable="_ad_" in variant,
            llvm_path=llvm_path if _variant_device(variant) == "llvm" else None,
        )
        log.info("Mitsuba variant %s", variant)
        return _current
    raise BackendError("no Mitsuba variant works here (" + "; ".join(errors) + f"); {INSTALL_HINT}")


def current_backend() -> Backend | None:
    """The backend chosen by :func:`set_backend`, or None before the first call."""
    return _current


def ensure_backend(differentiable: bool = False) -> Backend:
    """The current backend, choosing the default one first if none was chosen.

    Args:
        differentiable: fail unless the variant supports gradients.
    """
    backend = _current or set_backend(allow_scalar=not differentiable)
    if differentiable and not backend.differentiable:
        raise BackendError(
            f"variant {backend.variant} cannot differentiate; call set_backend() with an *_ad_* variant"
        )
    return backend
