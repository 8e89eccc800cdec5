"""The settings of a dataset build, and the hash that says whether a finished subject is current.

:class:`BuildConfig` holds everything that changes what is written for a subject; how a run is
executed (workers, executor, shard, progress) lives in :class:`RunOptions` and never changes a
byte of the output, so it is not hashed.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from typing import Literal

from diffav.errors import InputError

# Bump when the per-subject output changes for the same settings: finished subjects of an older
# builder then no longer count as done, and a resumed build renders them again.
BUILDER_VERSION = 1

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class BuildConfig:
    """What a subject's samples are made of. Resolutions in pixels, angles in degrees.

    Attributes:
        res: view width and height.
        uv_res: side of the partial texture, segmentation and visibility maps.
        spp: path-tracing samples per pixel of the frontal (training) views.
        aux_spp: samples per pixel of the orbit and segmentation views; 0 means spp / 4.
        frontal: random, roughly frontal views per subject (yaw in [-90, 90]), one sample each.
        orbit: evenly spaced views around the subject (registration init).
        seg_views: views on two elevation rings for segmentation projection.
        seed: everything random (cameras, lighting, backgrounds, corruption) derives from it.
        corrupt: apply DensePose-like corruption to the IUV before the partial maps are taken.
        shading: 'lit' path traces random studio lighting; 'albedo' renders the surface
            colour with no shading (Mitsuba's 'aov' integrator), to check the UV lookup.
        fov: horizontal field of view.
        contact_sheets: write contact/<subject>.png (not hashed: cosmetic).
    """

    res: int = 256
    uv_res: int = 256
    spp: int = 64
    aux_spp: int = 0
    frontal: int = 10
    orbit: int = 8
    seg_views: int = 20
    seed: int = 0
    corrupt: bool = False
    shading: Literal["lit", "albedo"] = "lit"
    fov: float = 40.0
    contact_sheets: bool = True

    @property
    def orbit_spp(self) -> int:
        """Samples per pixel of the cheaper orbit and segmentation views."""
        return int(self.aux_spp) if self.aux_spp > 0 else max(1, int(self.spp) // 4)

    def validate(self) -> BuildConfig:
        """Raise InputError (one line, naming the option) for a bad value; return self."""
        for name in ("res", "uv_res", "spp", "frontal"):
            _positive_int(name, getattr(self, name))
        for name in ("orbit", "seg_views", "aux_spp", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"--{name.replace('_', '-')} must be a non-negative integer, got {value!r}")
        if self.res < 16:
            raise InputError(f"--res must be at least 16 pixels, got {self.res}")
        if self.shading not in ("lit", "albedo"):
            raise InputError(f"shading must be 'lit' or 'albedo', got {self.shading!r}")
        if not (math.isfinite(self.fov) and 0 < self.fov < 180):
            raise InputError(f"--fov must be in (0, 180) degrees, got {self.fov}")
        return self

    def hash(self) -> str:
        """Hex digest of every setting that changes a subject's files (with the builder version)."""
        d = asdict(self)
        d.pop("contact_sheets")
        d["aux_spp"] = self.orbit_spp
        d["builder_version"] = BUILDER_VERSION
        return hashlib.blake2b(json.dumps(d, sort_keys=True).encode(), digest_size=8).hexdigest()


@dataclass(frozen=True)
class RunOptions:
    """How a build runs; none of it changes the output.

    Attributes:
        shard: (i, n): take the subjects at positions i, i + n, ... of the sorted list.
        workers: processes on this machine (local), or CPUs of a local Ray cluster.
        executor: 'local' (in process, or a spawn pool when workers > 1) or 'ray'.
        address: a Ray cluster to join (ray.init(address=...)); None starts a local one.
        resume: skip subjects whose samples file matches this config.
        progress: show a progress bar over subjects.
    """

    shard: tuple[int, int] = (0, 1)
    workers: int = 1
    executor: str = "local"
    address: str | None = None
    resume: bool = True
    progress: bool = True

    def validate(self) -> RunOptions:
        i, n = self.shard
        if n < 1 or not 0 <= i < n:
            raise InputError(f"--shard must be i/N with 0 <= i < N, got {i}/{n}")
        _positive_int("workers", self.workers)
        if self.executor not in EXECUTORS:
            raise InputError(f"--executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.address is not None and self.executor != "ray":
            raise InputError(f"--address is only used by --executor ray (the executor is '{self.executor}')")
        return self


def parse_shard(spec: str) -> tuple[int, int]:
    """``"i/N"`` -> ``(i, N)``, checked."""
    try:
        a, b = (int(x) for x in str(spec).split("/"))
    except ValueError:
        raise InputError(f"--shard must look like i/N (e.g. 0/4), got {spec!r}") from None
    if b < 1 or not 0 <= a < b:
        raise InputError(f"--shard must be i/N with 0 <= i < N, got {spec!r}")
    return a, b


def _positive_int(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InputError(f"--{name.replace('_', '-')} must be a positive integer, got {value!r}")
