"""Optional SMPL backend, for users who hold SMPL's model files (``pip install 'diffav[smpl]'``).

The skinning math is ``smplx.lbs`` (``blend_shapes``, ``vertices2joints``, ``batch_rodrigues``,
``batch_rigid_transform``); the model file is read and validated here, not by ``smplx``.

Model files: only SMPL's ``.npz`` format is read, with ``np.load(..., allow_pickle=False)``, so
loading a model never runs code from the file. SMPL's official ``.pkl`` files are pickles (and
``smplx.SMPL`` unpickles whatever file it is given), so they are refused with the one-liner that
converts a trusted ``.pkl`` to ``.npz`` (:data:`PKL_TO_NPZ`).

SMPL's frame is the diffav world frame (Y up, facing +Z, metres, the person's left is +X), so no
change of axes is applied.

UVs: SMPL files hold no texture coordinates. Pass ``uv_obj``, an OBJ with SMPL's UV layout
(``vt`` lines and ``f v/vt ...`` faces over the model's vertices); without it a *placeholder*
cylindrical projection is used (see :func:`cylindrical_uv`).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import torch

from diffav.body.base import (
    COCO17_NAMES,
    PART_NAMES,
    BodyModel,
    BodyOutput,
    batch_size_of,
)
from diffav.errors import InputError, require

NUM_JOINTS = 24

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "L_hip", "R_hip", "spine1", "L_knee", "R_knee", "spine2", "L_ankle", "R_ankle",
    "spine3", "L_foot", "R_foot", "neck", "L_collar", "R_collar", "head", "L_shoulder",
    "R_shoulder", "L_elbow", "R_elbow", "L_wrist", "R_wrist", "L_hand", "R_hand",
)  # fmt: skip

# Part of PART_NAMES whose bone each SMPL joint drives (a vertex's dominant skinning joint).
_JOINT_PART: dict[str, str] = {
    "pelvis": "torso", "spine1": "torso", "spine2": "torso", "spine3": "torso",
    "L_collar": "torso", "R_collar": "torso", "neck": "head", "head": "head",
    "L_hip": "upper_leg_l", "R_hip": "upper_leg_r", "L_knee": "lower_leg_l",
    "R_knee": "lower_leg_r", "L_ankle": "foot_l", "R_ankle": "foot_r", "L_foot": "foot_l",
    "R_foot": "foot_r", "L_shoulder": "upper_arm_l", "R_shoulder": "upper_arm_r",
    "L_elbow": "lower_arm_l", "R_elbow": "lower_arm_r", "L_wrist": "hand_l", "R_wrist": "hand_r",
    "L_hand": "hand_l", "R_hand": "hand_r",
}  # fmt: skip
JOINT_TO_PART: tuple[int, ...] = tuple(PART_NAMES.index(_JOINT_PART[n]) for n in SMPL_JOINT_NAMES)

# COCO-17 keypoints 5..16 (shoulders to ankles) as SMPL joints.
COCO_BODY_JOINTS: tuple[int, ...] = (16, 17, 18, 19, 20, 21, 1, 2, 4, 5, 7, 8)
HEAD_JOINT = 15
SMPL_NUM_VERTICES = 6890
# COCO-17 keypoints 0..4 (nose, left/right eye, left/right ear) as keys of smplx's vertex_ids.
_COCO_FACE_KEYS = ("nose", "leye", "reye", "lear", "rear")

REQUIRED_ARRAYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights",
                   "kintree_table", "f")  # fmt: skip

PKL_TO_NPZ = (
    "python -c \"import pickle,sys,numpy as np; d=pickle.load(open(sys.argv[1],'rb'),"
    "encoding='latin1'); np.savez(sys.argv[2], **{k: np.array(d[k].toarray() "
    "if hasattr(d[k],'toarray') else d[k]) for k in ('v_template','shapedirs','posedirs',"
    "'J_regressor','weights','kintree_table','f')})\" SMPL_NEUTRAL.pkl SMPL_NEUTRAL.npz"
)
_PKL_HINT = (
    "diffav never unpickles model files; convert the official, trusted .pkl once to .npz "
    "(needs the chumpy and scipy packages, which the official files reference) with: "
    + PKL_TO_NPZ
)


def _smplx():
    return require("smplx", "smpl", "The SMPL backend")


def _lbs():
    return _smplx().lbs


# ----------------------------------------------------------------------------------- loading


def resolve_model_file(model_path: str | Path, gender: str = "neutral") -> Path:
    """The SMPL ``.npz`` file: ``model_path`` itself, or ``SMPL_<GENDER>.npz`` in that folder."""
    path = Path(model_path).expanduser()
    if path.is_dir():
        cand = path / f"SMPL_{gender.upper()}.npz"
        if cand.is_file():
            return cand
        if (path / f"SMPL_{gender.upper()}.pkl").is_file():
            raise InputError(f"{path / f'SMPL_{gender.upper()}.pkl'}: {_PKL_HINT}")
        raise InputError(f"{path}: folder holds no SMPL model file {cand.name}")
    if path.suffix.lower() in (".pkl", ".pickle"):
        raise InputError(f"{path}: SMPL .pkl files are pickles and are not read. {_PKL_HINT}")
    if not path.exists():
        raise InputError(f"{path}: SMPL model file not found")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    return path


def load_smpl_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read and validate an SMPL-format ``.npz`` without unpickling anything.

    Returns the arrays v_template (V, 3) float64, shapedirs (V, 3, S) float64, posedirs
    (V, 3, 207) float64, J_regressor (24, V) float64, weights (V, 24) float64,
    kintree_table (2, 24) int64 and f (F, 3) int64.

    Raises:
        InputError: naming the file, when it is unreadable, not an npz archive, holds pickled
            (object) arrays, lacks an array, or an array has the wrong type or shape.
    """
    path = Path(path)
    raw: dict[str, np.ndarray] = {}
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise InputError(f"{path}: not an .npz archive (it holds a single .npy array)")
        with npz:
            missing = [k for k in REQUIRED_ARRAYS if k not in npz.files]
            if missing:
                raise InputError(
                    f"{path}: SMPL model file lacks the array(s) {', '.join(missing)} "
                    f"(it has: {', '.join(sorted(npz.files)) or 'none'})"
                )
            for key in REQUIRED_ARRAYS:
                try:
                    raw[key] = np.asarray(npz[key])
                except ValueError as exc:  # object arrays need allow_pickle
                    raise InputError(
                        f"{path}: array '{key}' holds Python objects, which are not unpickled "
                        f"({exc}); save it as a plain numeric array (e.g. .toarray() for a "
                        f"scipy sparse matrix, np.array(x) for chumpy)"
                    ) from None
    except InputError:
        raise
    except FileNotFoundError:
        raise InputError(f"{path}: SMPL model file not found") from None
    except ValueError as exc:
        if "pickled" in str(exc):
            raise InputError(
                f"{path}: not an .npz archive (it looks like a pickle or is corrupt). "
                f"{_PKL_HINT}"
            ) from None
        raise InputError(f"{path}: corrupt or unreadable .npz file ({exc})") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise InputError(f"{path}: corrupt or unreadable .npz file ({exc})") from None
    return _validate_arrays(path, raw)


def _validate_arrays(path: Path, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    def fail(msg: str):
        raise InputError(f"{path}: {msg}")

    for key, arr in raw.items():
        if arr.dtype.kind not in "fiu":
            fail(f"array '{key}' has dtype {arr.dtype}, expected a numeric array")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            fail(f"array '{key}' holds NaN or infinite values")

    vt = raw["v_template"]
    if vt.ndim != 2 or vt.shape[1] != 3 or vt.shape[0] < 1:
        fail(f"v_template has shape {vt.shape}, expected (V, 3)")
    V = vt.shape[0]
    J = NUM_JOINTS

    sd = raw["shapedirs"]
    if sd.ndim != 3 or sd.shape[:2] != (V, 3) or sd.shape[2] < 1:
        fail(f"shapedirs has shape {sd.shape}, expected ({V}, 3, S)")

    P = 9 * (J - 1)
    pd = raw["posedirs"]
    if pd.shape == (V * 3, P):
        pd = pd.reshape(V, 3, P)
    if pd.shape != (V, 3, P):
        fail(f"posedirs has shape {pd.shape}, expected ({V}, 3, {P})")

    jr = raw["J_regressor"]
    if jr.shape != (J, V):
        fail(f"J_regressor has shape {jr.shape}, expected ({J}, {V})")

    w = raw["weights"]
    if w.shape != (V, J):
        fail(f"weights has shape {w.shape}, expected ({V}, {J})")

    kt = raw["kintree_table"]
    if kt.ndim != 2 or kt.shape != (2, J):
        fail(f"kintree_table has shape {kt.shape}, expected (2, {J})")
    if kt.dtype.kind == "f" and not np.array_equal(kt, np.round(kt)):
        fail("kintree_table holds non-integer values")
    parents = kt[0].astype(np.int64)
    parents[0] = -1  # the root's entry is arbitrary (2**32 - 1 in the official files)
    for i in range(1, J):
        if not 0 <= parents[i] < i:
            fail(f"kintree_table[0][{i}] = {parents[i]} is not an earlier joint's index")

    f = raw["f"]
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
        fail(f"f has shape {f.shape}, expected (F, 3)")
    if f.dtype.kind == "f" and not np.array_equal(f, np.round(f)):
        fail("f holds non-integer vertex indices")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= V:
        fail(f"f has vertex indices outside [0, {V})")

    kt_out = np.stack([parents, np.arange(J, dtype=np.int64)])
    return {
        "v_template": vt.astype(np.float64),
        "shapedirs": sd.astype(np.float64),
        "posedirs": pd.astype(np.float64),
        "J_regressor": jr.astype(np.float64),
        "weights": w.astype(np.float64),
        "kintree_table": kt_out,
        "f": f,
    }


# ----------------------------------------------------------------------------------- UVs


def read_uv_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse the ``vt`` and ``f`` lines of an OBJ, without merging or splitting vertices.

    Polygons are fan-triangulated. Every face corner must carry a texture index (``v/vt`` or
    ``v/vt/vn``); negative (relative) indices are supported.

    Returns:
        uv: (U, 2) float64 texture coordinates.
        faces: (F, 3) int64 0-based vertex indices.
        uv_faces: (F, 3) int64 0-based indices into ``uv``.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise InputError(f"{path}: UV OBJ file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read UV OBJ file ({exc})") from None

    n_v = 0
    uv: list[tuple[float, float]] = []
    faces: list[tuple[int, int, int]] = []
    uv_faces: list[tuple[int, int, int]] = []

    def index(tok: str, count: int) -> int:
        i = int(tok)
        if i == 0:
            raise ValueError("OBJ indices start at 1")
        return i - 1 if i > 0 else count + i

    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        tag = parts[0]
        try:
            if tag == "v":
                n_v += 1
            elif tag == "vt":
                if len(parts) < 3:
                    raise ValueError("a vt line needs u and v")
                u, v = float(parts[1]), float(parts[2])
                if not (math.isfinite(u) and math.isfinite(v)):
                    raise ValueError("non-finite texture coordinate")
                uv.append((u, v))
            elif tag == "f":
                corners = parts[1:]
                if len(corners) < 3:
                    raise ValueError("a face needs at least 3 corners")
                vi, ti = [], []
                for c in corners:
                    fields = c.split("/")
                    if len(fields) < 2 or not fields[1]:
                        raise ValueError(f"face corner '{c}' has no texture index (v/vt)")
                    vi.append(index(fields[0], n_v))
                    ti.append(index(fields[1], len(uv)))
                for k in range(1, len(corners) - 1):
                    faces.append((vi[0], vi[k], vi[k + 1]))
                    uv_faces.append((ti[0], ti[k], ti[k + 1]))
        except ValueError as exc:
            raise InputError(f"{path}: line {lineno}: {exc}: {line.strip()[:80]!r}") from None

    if not uv:
        raise InputError(f"{path}: UV OBJ file has no 'vt' texture coordinates")
    if not faces:
        raise InputError(f"{path}: UV OBJ file has no faces")
    f = np.asarray(faces, dtype=np.int64)
    uf = np.asarray(uv_faces, dtype=np.int64)
    uv_arr = np.asarray(uv, dtype=np.float64)
    if uf.min() < 0 or uf.max() >= len(uv_arr):
        raise InputError(f"{path}: face texture indices outside the {len(uv_arr)} 'vt' lines")
    if f.min() < 0 or (n_v and f.max() >= n_v):
        raise InputError(f"{path}: face vertex indices outside the {n_v} 'v' lines")
    return uv_arr, f, uf


def _canonical(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate each (F, 3) face so its smallest index comes first; returns (rotated, gather)."""
    k = faces.argmin(axis=1)
    gather = (k[:, None] + np.arange(3)) % 3
    return np.take_along_axis(faces, gather, 1), gather


def match_uv_faces(
    path: Path, model_faces: np.ndarray, obj_faces: np.ndarray, obj_uv_faces: np.ndarray
) -> np.ndarray:
    """(F, 3) uv_faces aligned with ``model_faces``; the OBJ's faces may come in another order
    or start at another corner, but must be the model's faces with the same orientation."""
    F = len(model_faces)
    if len(obj_faces) != F:
        raise InputError(
            f"{path}: UV OBJ has {len(obj_faces)} (triangulated) faces but the SMPL model has "
            f"{F}; it is not a UV layout of this model"
        )
    if np.array_equal(obj_faces, model_faces):
        return obj_uv_faces
    canon_o, gather_o = _canonical(obj_faces)
    canon_uv = np.take_along_axis(obj_uv_faces, gather_o, 1)
    lookup = {tuple(r): i for i, r in enumerate(canon_o.tolist())}
    canon_m, gather_m = _canonical(model_faces)
    rows = np.empty(F, dtype=np.int64)
    for i, r in enumerate(canon_m.tolist()):
        j = lookup.get(tuple(r))
        if j is None:
            raise InputError(
                f"{path}: UV OBJ faces do not match the SMPL model's faces (model face {i} = "
                f"{model_faces[i].tolist()} is not in the OBJ); it is not a UV layout of this "
                f"model"
            )
        rows[i] = j
    out = np.empty_like(model_faces)
    np.put_along_axis(out, gather_m, canon_uv[rows], 1)
    return out


def cylindrical_uv(vertices: np.ndarray) -> np.ndarray:
    """(V, 2) placeholder per-vertex UVs: a cylindrical projection about the vertical axis.

    u = atan2(x, z) / 2pi + 0.5 about the centroid (the front, +Z, at u = 0.5; the seam at the
    back), v = height normalised to [0, 1] (head at v = 1). Used with ``uv_faces = faces``, so
    faces straddling the back seam span the texture's width and the arms overlap the torso: a
    stand-in so that UV-space code runs, not a layout to bake textures into.
    """
    c = vertices.mean(axis=0)
    x, y, z = (vertices - c).T
    u = np.arctan2(x, z) / (2.0 * np.pi) + 0.5
    lo, hi = y.min(), y.max()
    v = (y - lo) / max(hi - lo, 1e-12)
    return np.clip(np.stack([u, v], axis=1), 0.0, 1.0)


# ----------------------------------------------------------------------------------- model


class SMPLBody(BodyModel):
    """SMPL with free-form per-vertex offsets, through ``smplx``'s skinning functions.

    ``M(pose, shape, D) = W(T, J(shape), pose)`` with
    ``T = T_mu + B_s(shape) + B_p(pose) + D``: the offsets D are added to the rest template
    before skinning; the joints J are regressed from the shaped template without D, so clothing
    offsets never move the skeleton.

    Args:
        model_path: an SMPL model in ``.npz`` format (arrays v_template, shapedirs, posedirs,
            J_regressor, weights, kintree_table, f), or a folder holding ``SMPL_<GENDER>.npz``.
            ``.pkl`` files are refused (they are pickles): see :data:`PKL_TO_NPZ`.
        uv_obj: an OBJ with SMPL's UV layout (``vt`` lines and ``f v/vt ...`` faces that are the
            model's faces). None uses the placeholder :func:`cylindrical_uv` layout with
            ``uv_faces = faces``.
        gender: "neutral", "male" or "female"; picks the file when ``model_path`` is a folder.
        dtype: floating dtype of the model's buffers.
        num_betas: number of shape coefficients used (at most the file's; 10 as in smplx).

    Buffers (non-persistent): faces (F, 3), uv (U, 2), uv_faces (F, 3), part_labels (V,),
    v_template (V, 3), shapedirs (V, 3, S), posedirs (207, 3V), J_regressor (24, V),
    lbs_weights (V, 24), parents (24,).

    Raises:
        InputError: naming the file, when the model or UV file is missing, unreadable, a pickle,
            or malformed, or when the UV OBJ's faces are not the model's.
        MissingDependencyError: when ``smplx`` is not installed.
    """

    faces: torch.Tensor
    uv: torch.Tensor
    uv_faces: torch.Tensor
    part_labels: torch.Tensor
    v_template: torch.Tensor
    shapedirs: torch.Tensor
    posedirs: torch.Tensor
    J_regressor: torch.Tensor
    lbs_weights: torch.Tensor
    parents: torch.Tensor
    joint_names: tuple[str, ...] = COCO17_NAMES

    def __init__(
        self,
        model_path: str | Path,
        uv_obj: str | Path | None = None,
        gender: str = "neutral",
        dtype: torch.dtype = torch.float32,
        *,
        num_betas: int = 10,
    ):
        super().__init__()
        smplx = _smplx()
        if gender not in ("neutral", "male", "female"):
            raise InputError(f"gender must be 'neutral', 'male' or 'female', not {gender!r}")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, not {dtype}")
        if num_betas < 1:
            raise ValueError(f"num_betas must be >= 1, not {num_betas}")
        self.gender = gender
        self.model_file = resolve_model_file(model_path, gender)
        data = load_smpl_npz(self.model_file)

        v_template = data["v_template"]
        V = v_template.shape[0]
        faces = data["f"]
        S = min(num_betas, data["shapedirs"].shape[2])
        self._shape_dim = S

        if uv_obj is not None:
            self.uv_file: Path | None = Path(uv_obj)
            uv, obj_faces, obj_uv_faces = read_uv_obj(self.uv_file)
            uv_faces = match_uv_faces(self.uv_file, faces, obj_faces, obj_uv_faces)
        else:
            self.uv_file = None
            uv, uv_faces = cylindrical_uv(v_template), faces.copy()

        joint_part = np.asarray(JOINT_TO_PART, dtype=np.int64)
        part_labels = joint_part[data["weights"].argmax(axis=1)]

        def buf(name: str, arr: np.ndarray, dt: torch.dtype = dtype):
            self.register_buffer(name, torch.as_tensor(arr).to(dt).contiguous(), persistent=False)

        buf("faces", faces, torch.int64)
        buf("uv", uv)
        buf("uv_faces", uv_faces, torch.int64)
        buf("part_labels", part_labels, torch.int64)
        buf("v_template", v_template)
        buf("shapedirs", data["shapedirs"][:, :, :S])
        # As smplx.SMPL: (V, 3, 207) -> (207, V*3), row-major over (vertex, axis).
        buf("posedirs", data["posedirs"].reshape(V * 3, -1).T)
        buf("J_regressor", data["J_regressor"])
        buf("lbs_weights", data["weights"])
        buf("parents", data["kintree_table"][0], torch.int64)

        # COCO-17 nose/eyes/ears: smplx's SMPL vertex ids when the topology is SMPL's.
        if V == SMPL_NUM_VERTICES:
            ids = smplx.vertex_ids.vertex_ids["smplh"]
            self._face_vertex_ids: tuple[int, ...] | None = tuple(
                int(ids[k]) for k in _COCO_FACE_KEYS
            )
        else:
            self._face_vertex_ids = None

    @property
    def num_joints(self) -> int:
        """24 SMPL joints in ``pose`` (B, 24, 3); joint 0 is the global orientation."""
        return NUM_JOINTS

    @property
    def shape_dim(self) -> int:
        """Number of betas S."""
        return self._shape_dim

    def default_shape(self, batch_size: int = 1) -> torch.Tensor:
        """(B, S) zeros: SMPL's mean shape."""
        return self.v_template.new_zeros(batch_size, self._shape_dim)

    def _arg(self, x: torch.Tensor | None, shape: tuple[int, ...], name: str) -> torch.Tensor:
        ref = self.v_template
        if x is None:
            return ref.new_zeros(shape)
        if name == "pose" and tuple(x.shape) == (shape[0], NUM_JOINTS * 3):
            x = x.reshape(shape)
        if tuple(x.shape) != shape:
            raise ValueError(f"{name} has shape {tuple(x.shape)}, expected {shape}")
        return x.to(device=ref.device, dtype=ref.dtype)

    def forward(
        self,
        pose: torch.Tensor | None = None,
        shape: torch.Tensor | None = None,
        offsets: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
    ) -> BodyOutput:
        """Pose and shape SMPL; batched and differentiable in every argument.

        Args:
            pose: (B, 24, 3) (or (B, 72)) axis-angle rotations, radians, in SMPL's joint order.
                ``pose[:, 0]`` is the global orientation, applied about the root (pelvis) joint
                as in SMPL/smplx, so parameters from other SMPL tools can be used unchanged.
                None is the rest pose.
            shape: (B, S) betas. None is the mean shape.
            offsets: (B, V, 3) free-form offsets D in metres, added to the rest template before
                skinning (pose blend shapes included); they do not move the joints.
            transl: (B, 3) translation in metres, added after posing.

        Returns:
            BodyOutput with vertices (B, V, 3), rest_vertices (B, V, 3)
            ``T = T_mu + B_s + B_p + D`` (before skinning and translation) and joints (B, 17, 3)
            COCO-17 of the posed body without offsets: body keypoints are SMPL joints, the
            nose/eyes/ears smplx's SMPL vertices (the head joint for a non-SMPL topology).
        """
        lbs = _lbs()
        B = batch_size_of(pose, shape, offsets, transl)
        V, J = self.v_template.shape[0], NUM_JOINTS
        dtype = self.v_template.dtype
        pose = self._arg(pose, (B, J, 3), "pose")
        shape = self._arg(shape, (B, self._shape_dim), "shape")
        transl = self._arg(transl, (B, 3), "transl")

        v_shaped = self.v_template + lbs.blend_shapes(shape, self.shapedirs)  # (B, V, 3)
        joints_rest = lbs.vertices2joints(self.J_regressor, v_shaped)  # (B, 24, 3), no offsets
        rot = lbs.batch_rodrigues(pose.reshape(-1, 3)).view(B, J, 3, 3)
        ident = torch.eye(3, dtype=dtype, device=rot.device)
        pose_feature = (rot[:, 1:] - ident).reshape(B, -1)  # (B, 207)
        v_posed = v_shaped + (pose_feature @ self.posedirs).view(B, V, 3)
        rest = v_posed if offsets is None else v_posed + self._arg(offsets, (B, V, 3), "offsets")

        posed_joints, rel = lbs.batch_rigid_transform(rot, joints_rest, self.parents, dtype=dtype)
        T = torch.matmul(self.lbs_weights, rel.reshape(B, J, 16)).view(B, V, 4, 4)
        R, t = T[..., :3, :3], T[..., :3, 3]
        vertices = torch.einsum("bvij,bvj->bvi", R, rest) + t

        if self._face_vertex_ids is not None:
            ids = list(self._face_vertex_ids)
            face_kp = torch.einsum("bvij,bvj->bvi", R[:, ids], v_posed[:, ids]) + t[:, ids]
        else:
            face_kp = posed_joints[:, [HEAD_JOINT] * 5]
        keypoints = torch.cat([face_kp, posed_joints[:, list(COCO_BODY_JOINTS)]], dim=1)

        shift = transl[:, None]
        return BodyOutput(vertices=vertices + shift, rest_vertices=rest, joints=keypoints + shift)

    def extra_repr(self) -> str:
        uv = self.uv_file if self.uv_file is not None else "placeholder cylindrical"
        return (
            f"model={self.model_file}, gender={self.gender}, V={self.num_vertices}, "
            f"F={self.faces.shape[0]}, betas={self._shape_dim}, uv={uv}"
        )
