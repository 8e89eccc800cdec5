"""The product dataset: what ``diffav avatar`` really feeds the completion, with the truth.

A sample is a generated subject (:mod:`diffav.data.synth`, preset ``product``: the ordinary
subjects with the cases the job gets wrong mixed in, :mod:`diffav.data.synth.cases`) path traced
as a user's photo under varied light over varied backdrops (:mod:`diffav.data.synth.photo`),
then put through the photo job's own stages as a user runs it: MediaPipe's mask and keypoints,
the default focal length, the fit, the shipped garment parser's labels and the partial maps
(:func:`diffav.photo.pipeline.gather_evidence` and :func:`~diffav.photo.pipeline.completion_inputs`,
called by :mod:`diffav.photo.product_data`; this module is the layout, the settings and the
checks, below the photo layer). Its targets are the subject's true albedo, labels and
displacement in UV. Build it with ``diffav dataset build --mode product --out DIR --n N``.

Layout (paths in the manifest are relative to OUT)::

    OUT/product.json                  the settings (and their hash), the last run's summary
    OUT/manifest.jsonl                one line per finished sample, sorted by name
    OUT/samples/<sample>/             photo.png person_mask.png occluder_mask.png   the photo, its truth
                                      mask.png keypoints.json labels.png fit.json   the job's detection, fit, labels
                                      partial_texture.png partial_segmentation.png visibility.png confidence.png
                                      gt_texture.png gt_segmentation.png gt_displacement.exr truth.json
                                      sample.json (the manifest line; its presence marks the sample done)

A sample is written into a temporary folder beside its final one and renamed into place whole,
so a killed run leaves either a finished sample or nothing (a leftover temporary folder is
removed by the next run). Sample ``i`` of seed ``s`` depends on ``(s, i)`` and the settings
alone, so shards, workers and reruns give the same samples. A sample whose photo the job
refuses (MediaPipe finds no one) is recorded as rejected in its ``sample.json`` (a rerun does
not retry it) and is not in the manifest.

Sizing for 2 CPU cores. Measured here on 2026-12-22 (``/tmp`` build of samples 10-13 of seed 2
at the defaults below, one process, ``time.process_time`` round each sample): **17-21 CPU
seconds per sample** (25 for the first, with the start-up), the job's fit (200 keypoint + 40
silhouette iterations) the largest part, then generating the subject at a 512² texture, the
384x512 32-spp render, MediaPipe and the parser. Wall time was 69-79 s per sample because six
sessions shared the two cores (load average 17-18); on two idle cores, two workers make about
2 x 3600 / 20 = 360 samples an hour.

Training decides the rest. The shipped texture network (width 16, 128² UV) trained 1856 steps of
batch 8 in 83 min on this shared CPU (about 2.7 s a step, the critic included); a few hours give
about 4000 steps, 32 000 sample presentations. At 256² a step costs about four times as much
(four times the texels), leaving some 1000 steps: too few. At 128² one texel is about 1.2 cm on
the torso, fine enough for a print, a tie or a stripe of a few centimetres. So: **128² UV**
(the default), and **about 1500-2000 samples** for 15-20 epochs of those 4000 steps (fewer
samples would be seen 50+ times each and learnt by heart; more cost build time the steps cannot
use): about 9-11 CPU hours of building, a night or two in the background at low priority. A
first build of 60-100 samples (a few hours at ``nice -n 19`` on the shared machine) is enough
to start training and see whether the learned completion beats the rules.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

from diffav.data.synth.config import PRESETS
from diffav.errors import InputError
from diffav.io.atomic import write_bytes
from diffav.io.manifest import dumps, read_lines

PRODUCT_VERSION = 1
MANIFEST = "manifest.jsonl"
SETTINGS = "product.json"
SAMPLES = "samples"
DONE = "sample.json"
# Seeds the benchmarks score on: a training build must not draw its subjects from them.
# (eval/ is not a package: bench_novel_views' VALIDATION_SEED and TEST_SEED are repeated here.)
RESERVED_SEEDS = {31: "bench_novel_views' validation seed", 53: "bench_novel_views' test seed (scored once per release)",
                  29: "bench_photo's subjects and the demo's", 1: "the refinement's tuning seed", 30: "guided's and the refinement's tuning photos"}
# What a sample's manifest line points at, by the names CompletionDataset reads.
INPUT_FILES = {
    "photo": "photo.png", "person_mask": "person_mask.png", "occluder_mask": "occluder_mask.png", "mask": "mask.png",
    "keypoints": "keypoints.json", "labels": "labels.png", "fit": "fit.json", "partial_texture": "partial_texture.png",
    "partial_segmentation": "partial_segmentation.png", "visibility": "visibility.png", "confidence": "confidence.png",
    "truth": "truth.json",
}
GT_FILES = {"texture": "gt_texture.png", "segmentation": "gt_segmentation.png", "displacement": "gt_displacement.exr"}


@dataclass(frozen=True)
class ProductConfig:
    """What the product samples are made of (everything here is hashed into each sample).

    Attributes:
        n: samples to build (sample i is subject start + i of the seed).
        start: the first subject index.
        seed: the subjects' seed; a training seed (31 and 53, bench_novel_views' validation and test seeds, and 29, 30 and 1 are refused).
        preset: synth preset of the subjects ('product' mixes in the cases the job gets wrong).
        uv_res: side of the partial maps and of the targets, texels.
        texture_res: side of the subject's texture the photo is rendered with, texels.
        width: photo width, pixels.
        height: photo height, pixels.
        spp: path-tracing samples per pixel of the photo.
        allow_held_out: build from a reserved seed anyway (an evaluation set, never training).
        keypoint_iters: the fit's keypoint iterations; None: the job's default (leave it: the samples are then what the job makes).
        silhouette_iters: the fit's silhouette iterations; None: the job's default.
    """

    n: int = 60
    start: int = 0
    seed: int = 2
    preset: str = "product"
    uv_res: int = 128
    texture_res: int = 512
    width: int = 384
    height: int = 512
    spp: int = 32
    allow_held_out: bool = False
    keypoint_iters: int | None = None
    silhouette_iters: int | None = None

    def validate(self) -> ProductConfig:
        """Raise InputError (one line, naming the option) for a bad value; return self."""
        for name in ("n", "uv_res", "texture_res", "width", "height", "spp"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
        for name in ("start", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(f"--{name} must be a non-negative integer, got {v!r}")
        for name in ("keypoint_iters", "silhouette_iters"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise InputError(f"--{name.replace('_', '-')} must be a non-negative integer, got {v!r}")
        if min(self.width, self.height) < 128:
            raise InputError(f"--width and --height must be at least 128 pixels (the job's smallest photo), got {self.width}x{self.height}")
        if self.uv_res < 16:
            raise InputError(f"--uv-res must be at least 16 texels, got {self.uv_res}")
        if self.preset not in PRESETS:
            raise InputError(f"--preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        if self.seed in RESERVED_SEEDS and not self.allow_held_out:
            raise InputError(f"--seed {self.seed} is {RESERVED_SEEDS[self.seed]}: training data must come from another seed "
                             f"(--allow-held-out builds an evaluation set from it)")
        return self

    def hash(self) -> str:
        """Hex digest of every setting that changes a sample (n and start choose which samples)."""
        d = asdict(self)
        for k in ("n", "start", "allow_held_out"):
            d.pop(k)
        d["product_version"] = PRODUCT_VERSION
        return hashlib.blake2b(json.dumps(d, sort_keys=True).encode(), digest_size=8).hexdigest()

    def indices(self) -> list[int]:
        return list(range(self.start, self.start + self.n))


def sample_name(index: int) -> str:
    return f"sample_{index:05d}"


def sample_dir(out: Path, name: str) -> Path:
    return Path(out) / SAMPLES / name


def sample_record(out: Path, name: str, config_hash: str) -> dict | None:
    """The ``sample.json`` of a finished sample built with these settings, else None."""
    try:
        rec = json.loads((sample_dir(out, name) / DONE).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("config_hash") == config_hash else None


def remove_stale(out: Path, name: str) -> None:
    """Clear what a killed or outdated build left of ``name``: its temporary folders, and its
    folder when that holds no current sample."""
    root = Path(out) / SAMPLES
    for tmp in root.glob(f".{name}.*.tmp"):
        shutil.rmtree(tmp, ignore_errors=True)
    final = root / name
    if final.exists():
        shutil.rmtree(final)


def temporary_dir(out: Path, name: str) -> Path:
    """A fresh temporary folder for ``name`` beside its final place (same file system)."""
    import os
    import secrets

    root = Path(out) / SAMPLES
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"
    tmp.mkdir()
    return tmp


def commit_dir(tmp: Path, out: Path, name: str) -> Path:
    """Move a finished sample's temporary folder into place (one rename: all or nothing)."""
    import os

    final = sample_dir(out, name)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def assemble_manifest(out: Path, names: list[str], config_hash: str) -> tuple[int, list[str], list[str]]:
    """Write ``manifest.jsonl`` from every finished sample of ``names`` (other shards' too).

    Returns:
        (lines written, names with no current sample, names rejected by the job).
    """
    lines, missing, rejected = [], [], []
    for name in sorted(names):
        rec = sample_record(out, name, config_hash)
        if rec is None:
            missing.append(name)
        elif rec.get("status") == "rejected":
            rejected.append(name)
        else:
            lines.append(dumps(rec))
    write_bytes(Path(out) / MANIFEST, ("\n".join(lines) + "\n").encode() if lines else b"")
    return len(lines), missing, rejected


def check_product_dataset(root: str | Path) -> list[dict]:
    """The manifest lines of a product dataset, after checking that every file they name exists.

    Raises:
        InputError (one line): no such folder, no manifest, a corrupt line, or samples whose files
        are missing (how many, the first few, and how to finish the build).
    """
    root = Path(root)
    manifest = root / MANIFEST if root.is_dir() else root
    if not manifest.is_file():
        raise InputError(f"{manifest}: no dataset manifest (build one with 'diffav dataset build --mode product')")
    lines = read_lines(manifest)
    base = manifest.parent
    broken = []
    for s in lines:
        rels = [*s.get("files", {}).values(), *(s.get("gt") or {}).values()]
        gone = [r for r in rels if not (base / r).is_file()]
        if gone:
            broken.append((s.get("subject", "?"), gone[0]))
    if broken:
        first = ", ".join(f"{n} ({g})" for n, g in broken[:3])
        raise InputError(f"{base}: {len(broken)} of {len(lines)} sample(s) in {manifest.name} have missing files, e.g. {first}; "
                         f"rerun the build with the same settings to redo them")
    return lines


def per_core_samples(seconds_per_sample: float, hours: float) -> int:
    """Samples one core builds in ``hours`` at ``seconds_per_sample``."""
    return math.floor(hours * 3600.0 / max(seconds_per_sample, 1e-9))
