"""Anny (PyPI ``anny``, Apache-2.0 code, CC0 MakeHuman assets): the default, free body model.

Anny's native frame is Z up with the body facing -Y; we rotate it into diffav's frame (Y up,
facing +Z) so that every backend agrees. The first ``anny.Anny()`` on a machine builds a cache
in ``~/.cache/anny`` (``ANNY_CACHE_DIR``); later loads take about 0.5 s. Nearly all of that build is
anny parsing some 6 million lines of MakeHuman blend-shape text one Python float at a time;
:func:`build_cache` parses them with numpy instead (the same numbers, bit for bit), and
``tools/build_anny_cache.py`` runs it at set-up time.
"""

from __future__ import annotations

import contextlib
import functools
import gzip
import hashlib
import importlib
import importlib.util
import inspect
import io
import logging
import os
import sys
import types
from pathlib import Path

import torch

from diffav.body.base import (
    COCO17_NAMES,
    PART_NAMES,
    BodyModel,
    BodyOutput,
    batch_size_of,
)
from diffav.core.geometry import Z_UP_TO_Y_UP
from diffav.core.native_output import quiet_native_output
from diffav.io.locks import atomic_save, folder_lock

log = logging.getLogger(__name__)

# Anny is Z-up: Anny (x, y, z) -> diffav (x, z, -y).
ANNY_TO_WORLD = torch.from_numpy(Z_UP_TO_Y_UP)

PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")


def bone_to_part(bone: str) -> str:
    """Map an Anny bone name (e.g. ``"lowerarm02.L"``) to a name in :data:`PART_NAMES`."""
    side = "l" if bone.endswith(".L") else "r" if bone.endswith(".R") else ""
    base = bone.split(".")[0]
    if base.startswith(("neck", "head", "eye", "jaw", "tongue")):
        return "head"
    if base.startswith(("shoulder", "upperarm")):
        return f"upper_arm_{side}"
    if base.startswith("lowerarm"):
        return f"lower_arm_{side}"
    if base.startswith(("wrist", "finger", "metacarpal")):
        return f"hand_{side}"
    if base.startswith("upperleg"):
        return f"upper_leg_{side}"
    if base.startswith("lowerleg"):
        return f"lower_leg_{side}"
    if base.startswith(("foot", "toe")):
        return f"foot_{side}"
    return "torso"  # root, pelvis, spine, clavicles


def cache_dir() -> Path:
    """Where anny keeps its model cache: ``ANNY_CACHE_DIR``, else ``~/.cache/anny``."""
    return Path(os.environ.get("ANNY_CACHE_DIR", Path.home() / ".cache" / "anny"))


def _cache_is_empty() -> bool:
    cache = cache_dir()
    return not cache.is_dir() or not any(p.is_file() for p in cache.rglob("*.safetensors"))


# The one anny function that _fast_load_blend_shape stands in for while a cache is built, pinned
# by the SHA-256 of its source (anny 0.6.2, anny/models/full_model.py). Any other source, and the
# build runs anny's own code unchanged.
_LOAD_BLEND_SHAPE_SHA256 = "8672c29d9597a9cc84ac221590d13b74cf833b37248e5ae7612aef2c39744f76"


def _read_target(filename) -> tuple:
    """(ids (N,) int64, offsets (N, 3) float64) of a MakeHuman ``.target.gz`` file: one
    ``index dx dy dz`` line per moved vertex. numpy's parser rounds decimals exactly as Python's
    ``float()`` does (IEEE-754 round-to-nearest), so the numbers are the ones anny reads."""
    import numpy as np

    with gzip.open(filename, "rt") as fh:
        text = fh.read()
    if not text.strip():  # anny ships a few empty targets (the average-muscle, average-weight ones)
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.float64)
    table = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2, comments=None)
    if table.shape[1] != 4:
        raise ValueError(f"{filename}: expected 4 columns (index dx dy dz), got {table.shape[1]}")
    ids = table[:, 0].astype(np.int64)
    if not np.array_equal(ids, table[:, 0]):
        raise ValueError(f"{filename}: non-integer vertex index")
    return ids, table[:, 1:]


def _fast_load_blend_shape(filename, vertices_count, world_transformation, dtype):
    """anny's ``full_model.load_blend_shape`` with a vectorised parser: same arguments, same
    checks, the same tensor bit for bit (a later line for a vertex wins, as in anny's loop)."""
    import numpy as np

    ids, offsets = _read_target(filename)
    if len(ids) and (ids.min() < 0 or ids.max() >= vertices_count):
        raise ValueError(f"{filename}: vertex index out of [0, {vertices_count})")
    # keep the last line of each vertex: unique() on the reversed rows finds last occurrences
    _, last = np.unique(ids[::-1], return_index=True)
    keep = len(ids) - 1 - last
    blend_shape = torch.zeros((vertices_count, 3), dtype=dtype)
    blend_shape[torch.from_numpy(ids[keep])] = torch.from_numpy(np.ascontiguousarray(offsets[keep])).to(dtype)
    # Blend shapes were expressed in decimeters
    return world_transformation.apply(blend_shape)


@contextlib.contextmanager
def _fast_blend_shape_parser():
    """While anny builds its cache, parse blend shapes with :func:`_fast_load_blend_shape`, but
    only where anny's ``load_blend_shape`` is the exact source it was checked against; otherwise
    (another anny release, or ``DIFFAV_ANNY_SLOW_BUILD=1``) anny runs unchanged. Restored on exit."""
    from anny.models import full_model

    original = getattr(full_model, "load_blend_shape", None)
    try:
        source = inspect.getsource(original) if original is not None else ""
    except (OSError, TypeError):
        source = ""
    if os.environ.get("DIFFAV_ANNY_SLOW_BUILD") or hashlib.sha256(source.encode()).hexdigest() != _LOAD_BLEND_SHAPE_SHA256:
        log.info("anny's load_blend_shape is not the checked one; building anny's cache with its own parser")
        yield False
        return
    full_model.load_blend_shape = _fast_load_blend_shape
    try:
        yield True
    finally:
        full_model.load_blend_shape = original


def _import_roma_lazily() -> None:
    """Import roma (anny imports it) without importing all of ``torch._dynamo``: roma's module
    body wraps two functions in ``torch._dynamo.disable``, which costs 2.6 s of every cold start
    that loads the body (most of a ``diffav edit`` start-up). ``torch._disable_dynamo`` is the
    same wrapper, importing dynamo only on its first call, so roma's import gets that instead;
    any other use of ``torch._dynamo`` afterwards imports the real module as before."""
    if "roma" in sys.modules or "torch._dynamo" in sys.modules:
        return
    import types

    shim = types.SimpleNamespace(disable=torch._disable_dynamo)
    torch._dynamo = shim
    try:
        import roma  # noqa: F401
    except AttributeError:  # a roma that needs more of torch._dynamo: import it the normal way
        for name in [m for m in sys.modules if m == "roma" or m.startswith("roma.")]:
            del sys.modules[name]
    finally:
        if torch.__dict__.get("_dynamo") is shim:
            del torch._dynamo
    import roma  # noqa: F401,F811


class _Deferred(types.ModuleType):
    """A stand-in for a module that imports the real one on its first attribute access (and then
    hands every attribute on). Not :class:`importlib.util.LazyLoader`: an ``import`` of a module
    already in ``sys.modules`` reads its ``__spec__``, which would load a lazy module right there."""

    def __getattr__(self, attr: str):
        real = self.__dict__.get("_real")
        if real is None:
            for name in _DEFERRED:
                if isinstance(sys.modules.get(name), _Deferred):
                    del sys.modules[name]
            real = self._real = importlib.import_module(self.__name__)
        return getattr(real, attr)


# What _defer_trimesh stands in for: anny's model transforms import both at the top.
_DEFERRED = ("trimesh", "trimesh.graph")


def _defer_trimesh() -> None:
    """Let anny's ``import trimesh`` / ``import trimesh.graph`` bind :class:`_Deferred` stand-ins.
    anny calls trimesh only while it builds its cache (``trimesh.graph.connected_components``); a
    load from the cache never touches it, and its import was 0.46 s of the 1.7 s body load, on the
    avatar job's critical path (2 cores). A trimesh imported already, or not installed, is left alone."""
    if "trimesh" in sys.modules or importlib.util.find_spec("trimesh") is None:
        return
    for name in _DEFERRED:
        sys.modules[name] = _Deferred(name)


@contextlib.contextmanager
def _atomic_cache_entries():
    """anny's ``ModelData.save_safetensors`` (it writes cache entries in place) through
    :func:`~diffav.io.locks.atomic_save` while inside; put back on exit."""
    from anny.models.model_data import ModelData

    original = ModelData.__dict__.get("save_safetensors")
    if original is None:  # another anny: left as it is
        yield
        return
    ModelData.save_safetensors = atomic_save(original)
    try:
        yield
    finally:
        ModelData.save_safetensors = original


def _set_aside_unreadable_entries(cache: Path) -> list[Path]:
    """Rename every cache entry whose safetensors header does not read (a file truncated by a
    build killed before :func:`~diffav.io.locks.atomic_save`) to ``*.corrupt``; returns them."""
    from safetensors import safe_open

    bad = []
    for path in sorted(cache.rglob("*.safetensors")):
        try:
            with safe_open(str(path), framework="pt"):
                pass
        except Exception:  # noqa: BLE001  (SafetensorError, OSError: either way it cannot be loaded)
            aside = path.with_suffix(".corrupt")
            os.replace(path, aside)
            bad.append(aside)
    return bad


def _new_anny():
    """``anny.Anny()`` as diffav uses it (every default: rig ``anny``, topology ``anny``, no local
    changes, no facial actions, compact phenotype blend shapes), float64 as anny builds it.

    Two processes building the cache at once (two tests, a demo beside ``make test``) must not
    read each other's half-written entries: the build holds :func:`~diffav.io.locks.folder_lock`,
    and anny's entries are written whole or not at all (:func:`~diffav.io.locks.atomic_save`).
    An unreadable entry left by an older build is set aside (``*.corrupt``, one warning) and
    built again."""
    _import_roma_lazily()
    _defer_trimesh()
    import anny  # heavy: imports warp; kept out of `import diffav`
    from anny import paths as anny_paths
    from safetensors import SafetensorError

    cache = cache_dir()
    # anny read ANNY_CACHE_DIR once, at its import: the folder locked must be the one it writes.
    anny_paths.set_anny_cache_path(cache)
    with folder_lock(cache), _atomic_cache_entries(), _fast_blend_shape_parser():
        # the fast parser is consulted only when anny has to build a cache entry
        try:
            return anny.Anny()
        except SafetensorError:
            bad = _set_aside_unreadable_entries(cache)
            if not bad:
                raise
            log.warning("Anny's cache held unreadable entries (%s); set aside, building them again",
                        ", ".join(str(p) for p in bad))
            return anny.Anny()


def build_cache() -> Path:
    """Build anny's model cache for the body diffav uses (quietly), return its folder. A no-op
    load (about a second) when it is there already. ``tools/build_anny_cache.py`` calls this."""
    with _quiet_native_output():
        _new_anny()
    return cache_dir()


@functools.lru_cache(maxsize=2)
def _load_anny(dtype: torch.dtype):
    cache = cache_dir()
    if _cache_is_empty():
        print(f"diffav: building Anny's model cache in {cache} (first use on this machine; `make setup` builds it beforehand)", file=sys.stderr)
    # warp prints a banner, a CUDA-driver notice and kernel-compile lines from native code on
    # import and on the first skinning call; keep them out of CLI output. Errors still raise.
    with _quiet_native_output():
        _import_roma_lazily()
        import anny

        model = _new_anny().to(dtype)
        keypoints = anny.KeypointsRegressor.coco(model).to(dtype)
        model()  # compiles warp's skinning kernel now, quietly
    return model, keypoints


def _quiet_native_output():
    """Hold back everything written to fds 1 and 2 while inside (warp's banner, its CUDA-driver
    notice, kernel-compile lines): :func:`diffav.core.native_output.quiet_native_output`, whose
    one process-wide capture is safe beside MediaPipe's on another thread."""
    return quiet_native_output()


class AnnyBody(BodyModel):
    """Anny as a diffav :class:`BodyModel`: M(pose, shape, offsets) -> vertices.

    Args:
        dtype: float32 (fast) or float64 (gradient checks).

    ``shape`` holds Anny's phenotypes ``gender, age, muscle, weight, height, proportions`` in
    [0, 1] (0.5 is the average body). ``pose`` has one rotation per Anny bone (J = 104).
    """

    def __init__(self, dtype: torch.dtype = torch.float32):
        super().__init__()
        model, keypoints = _load_anny(dtype)
        # Anny holds its own buffers; keep it out of the module tree so state_dict() stays empty.
        object.__setattr__(self, "_anny", model)
        object.__setattr__(self, "_keypoints", keypoints)
        self.bone_names: tuple[str, ...] = tuple(model.bone_labels)
        self.joint_names = tuple(keypoints.labels)
        assert self.joint_names[:17] == COCO17_NAMES
        self.register_buffer("faces", model.get_triangular_faces().long().clone(), persistent=False)
        self.register_buffer("uv", model.texture_coordinates.to(dtype).clone(), persistent=False)
        self.register_buffer("uv_faces", model.face_texture_coordinate_indices.long().clone(), persistent=False)
        weights = model.vertex_bone_weights
        dominant = model.vertex_bone_indices.gather(1, weights.argmax(1, keepdim=True))[:, 0]
        bone_part = torch.tensor([PART_NAMES.index(bone_to_part(b)) for b in self.bone_names])
        self.register_buffer("part_labels", bone_part[dominant.long()], persistent=False)
        self.register_buffer("anny_to_world", ANNY_TO_WORLD.to(dtype), persistent=False)

    @property
    def num_joints(self) -> int:
        return len(self.bone_names)

    @property
    def shape_dim(self) -> int:
        return len(PHENOTYPES)

    @property
    def dtype(self) -> torch.dtype:
        return self.uv.dtype

    def default_shape(self, batch_size: int = 1) -> torch.Tensor:
        return torch.full((batch_size, self.shape_dim), 0.5, dtype=self.dtype, device=self.uv.device)

    def rest_pose(self, batch_size: int = 1) -> torch.Tensor:
        """(B, J, 3) zeros: Anny's rest pose (arms down at about 45 degrees)."""
        return torch.zeros(batch_size, self.num_joints, 3, dtype=self.dtype, device=self.uv.device)

    def rest_model(self, shape: torch.Tensor) -> dict:
        """Anny's rest model of phenotypes (B, 6): ``rest_vertices`` (B, V, 3) and
        ``rest_bone_poses`` (B, J, 4, 4), in Anny's own axes (Z up)."""
        m = self._anny
        B = shape.shape[0]
        coeffs = m._get_phenotype_blendshape_coefficients(
            shape,
            torch.zeros(B, len(m.local_change_labels), dtype=self.dtype, device=shape.device),
            torch.zeros(B, len(m.facial_action_labels), dtype=self.dtype, device=shape.device),
        )
        return m.get_rest_model(coeffs)

    def _deltas(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, J, 4, 4) Anny's local-ref deltas of a pose (B, J, 3): rotations, no translation.
        The root stays at rest inside Anny; :meth:`forward` applies the global orientation in the
        world frame, so that pose[:, 0] means the same for every backend."""
        import roma

        rot = roma.rotvec_to_rotmat(torch.cat([torch.zeros_like(pose[:, :1]), pose[:, 1:]], dim=1))
        delta = torch.eye(4, dtype=self.dtype, device=pose.device).repeat(pose.shape[0], self.num_joints, 1, 1)
        delta[..., :3, :3] = rot
        return delta

    def bone_heads(self, pose: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:
        """(B, J, 3) bone heads of pose (B, J, 3) on phenotypes (B, 6) by Anny's own forward
        kinematics, in Anny's axes, the root at rest (pose[:, 0] is ignored, as inside forward)."""
        rest = self.rest_model(shape)
        _, posed = self._anny.get_bone_transforms(self._deltas(pose), rest["rest_bone_poses"].expand(pose.shape[0], -1, 4, 4))
        return posed[..., :3, 3]

    def forward(self, pose=None, shape=None, offsets=None, transl=None) -> BodyOutput:
        """See :meth:`BodyModel.forward`. pose: (B, 104, 3), shape: (B, 6) phenotypes in [0, 1]."""
        import roma

        m = self._anny
        B = batch_size_of(pose, shape, offsets, transl)
        if shape is None:
            shape = self.default_shape(B)
        if shape.shape[-1] != self.shape_dim:
            raise ValueError(f"shape must be (B, {self.shape_dim}) phenotypes {PHENOTYPES}, got {tuple(shape.shape)}")
        if pose is None:
            pose = self.rest_pose(B)
        if pose.shape[1:] != (self.num_joints, 3):
            raise ValueError(f"pose must be (B, {self.num_joints}, 3) axis-angle, got {tuple(pose.shape)}")
        if offsets is not None and offsets.shape[1:] != (self.num_vertices, 3):
            raise ValueError(f"offsets must be (B, {self.num_vertices}, 3), got {tuple(offsets.shape)}")
        C = self.anny_to_world
        rest = self.rest_model(shape.expand(B, -1))
        bone_transforms, _ = m.get_bone_transforms(self._deltas(pose.expand(B, -1, -1)), rest["rest_bone_poses"].expand(B, -1, 4, 4))
        rest_v = rest["rest_vertices"].expand(B, -1, -1)
        if offsets is not None:
            clothed_rest = rest_v + offsets @ C  # world -> Anny axes is C^T; row vectors: D @ C
            both = m.get_skinned_vertices(torch.cat([rest_v, clothed_rest]), torch.cat([bone_transforms, bone_transforms]))
            naked, posed = both[:B], both[B:]
        else:
            clothed_rest = rest_v
            naked = posed = m.get_skinned_vertices(rest_v, bone_transforms)
        global_rot = roma.rotvec_to_rotmat(pose[:, 0]) @ C  # (B, 3, 3): Anny -> world, then orient
        t = transl[:, None] if transl is not None else 0.0
        vertices = posed @ global_rot.transpose(1, 2) + t
        joints = self._keypoints({"vertices": naked}) @ global_rot.transpose(1, 2) + t
        return BodyOutput(vertices=vertices, rest_vertices=clothed_rest @ C.T, joints=joints)


@functools.lru_cache(maxsize=2)
def default_body(dtype: torch.dtype = torch.float32) -> AnnyBody:
    """A shared :class:`AnnyBody` (loading once per process)."""
    return AnnyBody(dtype)
