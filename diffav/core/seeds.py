"""Seeds derived from names, the same in every process."""

from __future__ import annotations

import hashlib


def stable_seed(*parts) -> int:
    """A 32-bit seed from any printable parts, the same in every process (unlike ``hash()``)."""
    key = "/".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.blake2b(key, digest_size=4).digest(), "little")
