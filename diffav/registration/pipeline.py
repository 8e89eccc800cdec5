"""``register_scan``: a scan file in, a registered subject folder out.

Stages (each timed in the report): load and normalise the scan; render the orbit views;
find 2D joints; initialise from them; non-rigid registration; turn everything so the body
faces +Z; Mitsuba refinement; bake texture and displacement; render the segmentation views and
label them with the garment parser (or the labels given) and stitch them by graph cut; metrics; contact sheet; write.
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from diffav.body import default_body
from diffav.body.anny_body import PHENOTYPES
from diffav.core.labels import GARMENT_LABELS
from diffav.core.metrics import masked_psnr
from diffav.errors import InputError
from diffav.fit.prior import PoseSpace
from diffav.fit.surface import SurfaceTarget
from diffav.io.atomic import check_writable_dir, write_json
from diffav.io.images import linear_to_srgb8, read_image, read_label_map, write_png
from diffav.nn.parser import GarmentParser, shipped_parser_path
from diffav.registration import bake, metrics, segment
from diffav.registration import fit as fitting
from diffav.registration.closest import MeshQuery
from diffav.registration.fit import ScanFitConfig
from diffav.registration.keypoints import (
    detect_keypoints,
    keypoints_json,
    load_keypoints,
)
from diffav.registration.refine import ScanRefineConfig, refine_registration
from diffav.registration.scan import load_scan
from diffav.registration.segment import mean_iou
from diffav.registration.sheet import contact_sheet
from diffav.registration.views import orbit_cameras, render_views, seg_cameras
from diffav.registration.writer import write_registered_subject
from diffav.uv import dilate_map, rasterize_uv


@dataclass
class RegisterConfig:
    """Register a scan (a mesh file) to the body model and write a subject folder that 'diffav dataset build' reads like a generated one.

    Attributes:
        scan: the scan, any mesh trimesh reads (OBJ+MTL with a texture, PLY with vertex colours, GLB).
        out: the subject folder to write (put it inside the folder given to 'dataset build --scans').
        views_labels: folder of per-view label images seg_NNN.png (ids; 0 = unlabelled) for the segmentation views written to OUT/views/seg/, instead of the garment parser.
        keypoints: a per-view 2D keypoint JSON (COCO-17, see diffav.registration.keypoints) instead of MediaPipe.
        scan_labels: per-face garment labels of the scan (.npy, one integer per face, e.g. a generated scan's scan_face_labels.npy) to stitch the segmentation from instead of the garment parser. A generated scan's file is its ground truth, so it is read only when given here; otherwise it only scores the result.
        parser: garment parser weights that label the segmentation views (default: the shipped parser.safetensors).
        ground_truth: folder with the true registration.npz (and gt maps, scan_face_labels.npy) for metrics only (default: the scan's folder when it holds one).
        units: units of the file: auto, m, cm or mm.
        up: up axis of the file: auto, y or z.
        uv_res: size of the UV maps (gt_texture, gt_segmentation, gt_displacement).
        texture_res: size of the scan's baked texture (scan.png).
        views: orbit views rendered for the keypoint initialisation.
        view_res: their size, pixels.
        seg_views: views the segmentation is stitched from.
        seg_res: their size, pixels.
        refine: run the Mitsuba (differentiable render) refinement.
        fit: iterations and weights of the fits.
        refinement: settings of the Mitsuba refinement.
        contact_sheet: write contact_sheet.png.
        progress: show a progress bar.
        id: the subject id in params.json (default: the output folder's name).
    """

    scan: str
    out: str
    views_labels: str | None = None
    keypoints: str | None = None
    scan_labels: str | None = None
    parser: str | None = None
    ground_truth: str | None = None
    units: str = "auto"
    up: str = "auto"
    uv_res: int = 512
    texture_res: int = 1024
    views: int = 8
    view_res: int = 320
    seg_views: int = 20
    seg_res: int = 256
    refine: bool = True
    fit: ScanFitConfig = field(default_factory=ScanFitConfig)
    refinement: ScanRefineConfig = field(default_factory=ScanRefineConfig)
    contact_sheet: bool = True
    progress: bool = True
    id: str | None = None


@dataclass
class RegistrationResult:
    """Everything the subject folder is written from (see :mod:`diffav.registration.writer`)."""

    scan: object
    pose: np.ndarray
    shape: np.ndarray
    offsets: np.ndarray
    vertices: np.ndarray
    displacement: np.ndarray
    scan_uv: np.ndarray
    scan_uv_faces: np.ndarray
    texture: object | None
    gt_texture: np.ndarray | None
    segmentation: object | None
    face_labels: np.ndarray | None
    report: dict
    contact_sheet: np.ndarray | None = None

    def params(self, files: list[str]) -> dict:
        r = self.report
        return {
            "id": r["id"],
            "source": "registered",
            "body": "anny",
            "phenotype": {k: round(float(v), 6) for k, v in zip(PHENOTYPES, self.shape)},
            "uv_res": r["settings"]["uv_res"],
            "texture_res": r["settings"]["texture_res"],
            "labels": self.segmentation.label_names if self.segmentation is not None else None,
            "scan": {"vertices": len(self.scan.vertices), "faces": len(self.scan.faces), "texcoords": len(self.scan_uv)},
            "files": files,
            "registration": {k: r[k] for k in ("input", "metrics", "skipped", "seconds", "seconds_total", "cpu_seconds_total")},
        }


class _Stages:
    """Wall time per stage, and a progress bar over weighted stages."""

    def __init__(self, weights: dict[str, int], progress: bool):
        from tqdm import tqdm

        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}
        self.weights = weights
        self.bar = tqdm(total=sum(weights.values()), desc="register", unit="step", disable=not progress, leave=False)

    @contextmanager
    def __call__(self, name: str):
        self.bar.set_postfix_str(name)
        t0, c0 = time.perf_counter(), time.process_time()
        done = self.bar.n
        yield
        self.seconds[name] = round(self.seconds.get(name, 0.0) + time.perf_counter() - t0, 3)
        # CPU time of this process (all its threads): on a shared machine, wall time also
        # counts waiting for the CPU.
        self.cpu_seconds[name] = round(self.cpu_seconds.get(name, 0.0) + time.process_time() - c0, 3)
        self.bar.update(max(0, done + self.weights.get(name, 0) - self.bar.n))

    def tick(self) -> None:
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def read_face_labels(path: str | Path, scan, what: str = "--scan-labels") -> np.ndarray:
    """(F,) int64 per-face labels of ``scan`` from a .npy file.

    Raises:
        InputError: missing, unreadable, or not one integer per scan face.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} file not found")
    try:
        labels = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npy array ({exc})") from None
    if labels.ndim != 1 or len(labels) != len(scan.faces) or not np.issubdtype(labels.dtype, np.integer):
        raise InputError(f"{path}: expected ({len(scan.faces)},) integer labels, one per scan face, got {labels.shape} {labels.dtype}")
    return labels.astype(np.int64)


def _parser_path(cfg: RegisterConfig) -> Path | None:
    """The garment parser's weights: the given ones (which must exist), else the shipped ones
    when they are there."""
    if cfg.parser:
        if not Path(cfg.parser).is_file():
            raise InputError(f"{cfg.parser}: --parser weights not found")
        return Path(cfg.parser)
    p = shipped_parser_path()
    return p if p.is_file() else None


def _ground_truth(cfg: RegisterConfig) -> Path | None:
    if cfg.ground_truth:
        p = Path(cfg.ground_truth)
        if not (p / "registration.npz").is_file():
            raise InputError(f"{p}: no registration.npz for --ground-truth")
        return p
    p = Path(cfg.scan).parent
    return p if (p / "registration.npz").is_file() and (p / "params.json").is_file() else None


def _validate(cfg: RegisterConfig) -> None:
    if not Path(cfg.scan).exists():
        raise InputError(f"{cfg.scan}: mesh file not found")
    for name, lo, hi in (("uv_res", 16, 8192), ("texture_res", 16, 8192), ("view_res", 64, 2048), ("seg_res", 32, 2048)):
        v = getattr(cfg, name)
        if not lo <= v <= hi:
            raise InputError(f"--{name.replace('_', '-')} must be in [{lo}, {hi}], got {v}")
    if cfg.views < 2 or cfg.seg_views < 1:
        raise InputError(f"--views must be >= 2 and --seg-views >= 1, got {cfg.views} and {cfg.seg_views}")
    if cfg.views_labels and not Path(cfg.views_labels).is_dir():
        raise InputError(f"{cfg.views_labels}: --views-labels must be a folder of seg_NNN.png label images")
    check_writable_dir(cfg.out)


def write_views(folder: Path, views, keypoints: np.ndarray | None = None, keypoint_cameras=None) -> None:
    """Write renders (sRGB PNG) and cameras of views; the keypoints (found in
    ``keypoint_cameras``, default the views' own) as a keypoint JSON beside them."""
    folder.mkdir(parents=True, exist_ok=True)
    for v in views:
        if v.rgb is not None:
            write_png(folder / f"{v.camera.name}.png", linear_to_srgb8(v.rgb))
    write_json(folder / "cameras.json", [v.camera.to_dict() for v in views])
    if keypoints is not None:
        write_json(folder / "keypoints.json", keypoints_json(keypoints, keypoint_cameras or [v.camera for v in views]))


def register_scan(cfg: RegisterConfig) -> RegistrationResult:
    """Run every stage (see the module docstring) and write the subject folder.

    Raises:
        InputError: bad scan (empty, point cloud, absurd scale), no person found, bad options.
    """
    import torch

    _validate(cfg)
    f = cfg.fit
    weights = {"load": 1, "views": 2, "keypoints": 2, "init": f.yaw_starts + 2, "nonrigid": f.body_iters + f.free_iters,
               "refine": cfg.refinement.iters if cfg.refine else 0, "bake": 3, "segment": 3, "metrics": 2, "sheet": 1, "write": 1}
    st = _Stages(weights, cfg.progress)
    out = Path(cfg.out)
    skipped: dict[str, str] = {}
    metrics_out: dict = {}
    try:
        with st("load"):
            scan = load_scan(cfg.scan, cfg.units, cfg.up)
            face_labels = read_face_labels(cfg.scan_labels, scan) if cfg.scan_labels else None
            parser_path = _parser_path(cfg)
            gt_dir = _ground_truth(cfg)
            body = default_body()
            faces = body.faces.cpu().numpy()
            uv = body.uv.cpu().numpy().astype(np.float64)
            uv_faces = body.uv_faces.cpu().numpy()
            target = SurfaceTarget(scan.vertices, scan.faces, seed=f.seed)

        with st("views"):
            cams = orbit_cameras(scan.vertices, cfg.views, cfg.view_res)
            orbit = render_views(scan, cams, spp=16)

        with st("keypoints"):
            if cfg.keypoints:
                kp, kp_cams = load_keypoints(cfg.keypoints, [c.name for c in cams])
                if kp_cams is not None:
                    cams = kp_cams
                kp_source = f"file {cfg.keypoints}"
            else:
                kp = detect_keypoints([v.rgb for v in orbit])
                kp_source = "mediapipe 0.10.14 pose (model_complexity 1)"
            write_views(out / "views" / "orbit", orbit, kp, cams)
            term = fitting.KeypointTerm(cams, kp)
            found = int(term.valid.sum())
            if found < 2:
                raise InputError(
                    f"{cfg.scan}: no person found: body joints were detected in {found} of {len(cams)} views "
                    f"(is it a scan of a standing person? renders are in {out / 'views' / 'orbit'})"
                )

        space = PoseSpace(body, fitting.rest_keypoints(body))
        with st("init"):
            fit = fitting.fit_keypoints(body, space, term, np.zeros(3), f, progress=st.tick)

        with st("nonrigid"):
            fit = fitting.fit_nonrigid(body, space, fit, target, f, keypoints=term, progress=st.tick)

        # Into the body's frame: turn the scan and the fit about the vertical axis so the body
        # faces +Z, then move both so the body's root is at the origin (no translation left,
        # as registration.npz has none: body(pose, shape, offsets) gives its vertices).
        yaw = fit.facing_yaw()
        scan = scan.rotated_about_y(-yaw)
        fit = fit.rotated_about_y(-yaw)
        shift = fit.transl.double().numpy()
        scan = scan.transformed(np.eye(3), -shift)
        fit = fit.moved(-fit.transl)
        target = SurfaceTarget(scan.vertices, scan.faces, seed=f.seed)
        scan_query = MeshQuery(scan.vertices, scan.faces, k=6)
        before = metrics.scan_to_registration(scan.vertices, scan.faces, fit.free_vertices.numpy(), faces, n=20000)

        refine_report = None
        with st("refine"):
            if cfg.refine:
                fit, refine_report = refine_registration(body, space, fit, scan, target, cfg.refinement, progress=st.tick)
            else:
                skipped["refine"] = "turned off (--no-refine)"

        A = fit.free_vertices.numpy().astype(np.float64)
        with st("bake"):
            offsets = fitting.rest_offsets(body, space, fit)
            with torch.no_grad():
                pose = fit.pose(space)[0].cpu().numpy()
            displacement = bake.displacement_map(body, fit.shape.numpy(), offsets, cfg.uv_res)
            scan_uv, scan_uv_faces = bake.scan_uvs(scan.vertices, scan.faces, A, faces, uv, uv_faces)
            texture = gt_texture = None
            if scan.has_color:
                texture = bake.bake_texture(scan, scan_query, A, faces, uv, uv_faces, cfg.texture_res)
                gt_texture = linear_to_srgb8(bake.downsize(texture.texture, cfg.uv_res))
            else:
                skipped["texture"] = "the scan has no colour (no texture, vertex colours or material colour): nothing to bake"

        seg = None
        with st("segment"):
            # Colour only for people who label the views and for the colour clusters.
            seg_views = render_views(scan, seg_cameras(scan.vertices, cfg.seg_views, cfg.seg_res), spp=4, rgb=scan.has_color)
            write_views(out / "views" / "seg", seg_views)
            names = list(GARMENT_LABELS)
            if cfg.views_labels:
                images, source = segment.read_label_images(cfg.views_labels, seg_views), "user"
                seg_detail = f"label images {cfg.views_labels}"
                top = max(int(im.max()) for im in images)
                names = names if top < len(names) else [f"label_{i}" for i in range(top + 1)]
            elif face_labels is not None:
                images, source = segment.face_label_images(seg_views, face_labels), "scan_labels"
                seg_detail = f"per-face labels {cfg.scan_labels}"
                top = int(face_labels.max())
                names = names if top < len(names) else [f"label_{i}" for i in range(top + 1)]
            elif scan.has_color and parser_path is not None:
                images, source = segment.parser_label_images(seg_views, GarmentParser.load(parser_path)), "parser"
                seg_detail = f"garment parser {parser_path} on {len(seg_views)} views"
            elif scan.has_color:
                cl = segment.colour_cluster_labels(scan)
                images, source = segment.face_label_images(seg_views, cl), "colour-clusters"
                seg_detail = "k-means colour clusters (no garment parser weights found)"
                names = ["background"] + [f"colour_cluster_{i}" for i in range(1, int(cl.max()) + 1)]
            else:
                images = seg_detail = None
                skipped["segmentation"] = ("no labels: no --views-labels, no --scan-labels, and no colour for the garment parser "
                                           "(or to cluster)")
            if images is not None:
                raster, pts, nrm = bake.texel_surface(A, faces, uv, uv_faces, cfg.uv_res)
                seg = segment.segment_uv(seg_views, images, raster, pts, nrm, len(names), source, names)
                if face_labels is None:
                    # The written scan_face_labels.npy then comes from the stitched map too.
                    face_labels = _labels_at_faces(seg.labels, scan_uv, scan_uv_faces)

        with st("metrics"):
            after = metrics.scan_to_registration(scan.vertices, scan.faces, A, faces, n=50000)
            per_vertex = after.pop("per_vertex")
            before.pop("per_vertex")
            metrics_out["scan_to_registration"] = after
            metrics_out["scan_to_registration_before_refinement"] = before
            if refine_report is not None:
                metrics_out["refinement"] = refine_report
            if gt_dir is not None:
                metrics_out["ground_truth"] = _gt_metrics(gt_dir, scan, body, A, fit, space, texture, gt_texture, seg,
                                                          face_labels, cfg)

        sheet = None
        with st("sheet"):
            if cfg.contact_sheet:
                sheet = contact_sheet(scan, A, faces, uv, uv_faces, texture, seg, per_vertex)

        report = {
            "id": cfg.id or out.name,
            "input": {"scan": str(cfg.scan), "units": scan.units, "up": scan.up, "notes": scan.notes,
                      "to_world": np.round(scan.to_world, 8).tolist(), "keypoints": kp_source,
                      "keypoint_views_found": found, "scan_labels": cfg.scan_labels,
                      "segmentation_source": seg.source if seg is not None else None,
                      "segmentation_labels": seg_detail,
                      "ground_truth": str(gt_dir) if gt_dir else None},
            "settings": {k: v for k, v in asdict(cfg).items() if k not in ("scan", "out")},
            "fit_history": fit.history,
            "metrics": metrics_out,
            "skipped": skipped,
            "seconds": st.seconds,
            "cpu_seconds": st.cpu_seconds,
        }
        result = RegistrationResult(scan, pose, fit.shape.numpy(), offsets, A, displacement, scan_uv, scan_uv_faces,
                                    texture, gt_texture, seg, face_labels, report, sheet)
        with st("write"):
            report["seconds_total"] = round(sum(st.seconds.values()), 3)
            report["cpu_seconds_total"] = round(sum(st.cpu_seconds.values()), 3)
            write_registered_subject(out, result)
        report["seconds"] = st.seconds
        report["cpu_seconds"] = st.cpu_seconds
        return result
    finally:
        st.close()


def _labels_at_faces(label_map: np.ndarray, uv: np.ndarray, uv_faces: np.ndarray) -> np.ndarray:
    """(F,) label under each face's UV centroid (nearest labelled texel)."""
    H, W = label_map.shape
    full = dilate_map(label_map, label_map > 0, None)
    c = uv[uv_faces].mean(1)
    row = np.clip(((1 - c[:, 1]) * H).astype(int), 0, H - 1)
    col = np.clip((c[:, 0] * W).astype(int), 0, W - 1)
    return full[row, col].astype(np.int64)


def _gt_metrics(gt_dir: Path, scan, body, A, fit, space, texture, gt_texture, seg, face_labels, cfg) -> dict:
    """Errors against a generated subject's ground truth, in the registration's frame. The true
    labels (gt_segmentation.png, scan_face_labels.npy) are read here only, to score the
    segmentation, never to make it (unless given as --scan-labels)."""
    import torch

    reg = np.load(gt_dir / "registration.npz")
    M = scan.to_world

    def to_world(v):
        return np.asarray(v, np.float64) @ M[:3, :3].T + M[:3, 3]

    out = {"vertex_to_vertex": metrics.vertex_to_vertex(A, to_world(reg["vertices"]))}
    with torch.no_grad():
        naked_gt = body(pose=torch.from_numpy(reg["pose"])[None].to(body.dtype), shape=torch.from_numpy(reg["shape"])[None].to(body.dtype))
        naked = fit.body_output(body, space).vertices[0].double().numpy()
    out["body_vertex_to_vertex"] = metrics.vertex_to_vertex(naked, to_world(naked_gt.vertices[0].double().numpy()))
    out["shape_abs_error"] = np.round(np.abs(fit.shape.numpy() - reg["shape"]), 4).tolist()
    layout = rasterize_uv(body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), cfg.uv_res).mask
    if gt_texture is not None and (gt_dir / "gt_texture.png").is_file():
        gt = read_image(gt_dir / "gt_texture.png")[..., :3]
        if gt.shape[:2] == gt_texture.shape[:2]:
            out["texture_psnr_db"] = round(masked_psnr(gt_texture.astype(np.float64) / 255.0, gt, layout), 3)
    if seg is not None and (gt_dir / "gt_segmentation.png").is_file():
        gts = read_label_map(gt_dir / "gt_segmentation.png")
        if gts.shape == seg.labels.shape:
            out["segmentation_miou"] = round(mean_iou(seg.labels.astype(np.int64), gts.astype(np.int64)), 4)
    truth = gt_dir / "scan_face_labels.npy"
    # Given --scan-labels, the written labels are that file: nothing of the registration's to score.
    if seg is not None and seg.source != "scan_labels" and face_labels is not None and truth.is_file():
        try:
            true_faces = read_face_labels(truth, scan, "true face label")
        except InputError:
            true_faces = None  # a ground-truth folder of another scan: nothing to compare per face
        if true_faces is not None:
            # Per scan face: the labels written to scan_face_labels.npy (read back from the
            # stitched map) against the true ones.
            out["scan_face_label_miou"] = round(mean_iou(face_labels, true_faces), 4)
    return json.loads(json.dumps(out))
