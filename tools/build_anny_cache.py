"""Build Anny's model cache (``~/.cache/anny`` or ``ANNY_CACHE_DIR``) for the body diffav uses,
so that the first ``diffav demo`` or test does not pay for it. Idempotent: when the cache is
there, this is one warm load (a second or two). Run by ``make setup``. Safe beside another
build or first use of the same cache (a test, a demo): the second waits on the folder's lock and
loads what the first built; entries appear whole or not at all (:func:`diffav.io.locks.atomic_save`).

    .venv/bin/python tools/build_anny_cache.py
"""

from __future__ import annotations

import sys
import time


def main() -> int:
    from diffav.body.anny_body import _cache_is_empty, build_cache, cache_dir

    fresh = _cache_is_empty()
    if fresh:
        print(f"building Anny's model cache in {cache_dir()} ...", flush=True)
    t0 = time.perf_counter()
    path = build_cache()
    dt = time.perf_counter() - t0
    print(f"Anny's model cache {'built' if fresh else 'is there'} in {path} ({dt:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
