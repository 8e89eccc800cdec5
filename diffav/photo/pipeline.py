"""The photo -> avatar job behind ``diffav avatar``.

Stages: read the photo and find the person (user mask / keypoints first, MediaPipe for what is
missing); fit body and camera (keypoints, then the differentiable silhouette); take the partial
UV maps through the fitted body; label the garments (``--labels``, else the garment parser, else
the body's part prior); complete the maps with the shipped networks; assemble the avatar (fitted
shape and pose, decoded clothing offsets, completed texture); optionally refine the visible
texture and the camera against the photo; export; re-render from the photo's camera and
compare; turntable, reposing and reshaping animations; the report.

Output folder::

    avatar.glb  avatar.obj avatar.mtl avatar.png   the avatar (fitted pose; fit.json's camera sees it)
    texture.png segmentation.png displacement.exr  the completed maps at the models' UV resolution
    partial_texture.png                            what the completion saw of the photo
    partial_segmentation.png visibility.png        its labels and the texels it saw (for ``diffav edit``)
    fit.json                                       camera (OpenCV), pose, shape, keypoints, fit metrics
    turntable.gif [repose.gif reshape.gif]         animations
    report.json report.png                         metrics and timings; the visual summary
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from diffav.completion.methods import LEARNT_COMPLETIONS
from diffav.errors import InputError, MissingDependencyError
from diffav.io.atomic import (
    check_writable_dir,
    ensure_writable_dir,
    json_safe,
    write_json,
)
from diffav.io.images import write_exr, write_png
from diffav.photo.detect import MEDIAPIPE_LANDMARK_NAMES, WORLD_FRAME
from diffav.photo.flat import rerender_flat
from diffav.photo.inputs import (
    KEYPOINT_NAMES,
    PersonEvidence,
    check_person,
    default_focal_px,
    largest_person,
    load_keypoints,
    load_labels,
    load_mask,
    load_photo,
)
from diffav.photo.partial import composite_visible, photo_partial_maps
from diffav.photo.people import (
    hidden_warnings,
    parse_person,
    people_warnings,
    person_in_working_pixels,
)
from diffav.photo.report import build_report, write_report
from diffav.render.backend import set_backend

log = logging.getLogger(__name__)


@dataclass
class PhotoAvatarConfig:
    """Build a textured, animatable avatar from one photo of a person.

    Attributes:
        photo: the photo (JPEG or PNG, RGBA too: a real cut-out's alpha serves as the mask).
        out: output folder.
        mask: person mask, an image of the photo's size (white: the person). Wins over MediaPipe.
        keypoints: 2D keypoint JSON (OpenPose BODY_25/COCO-18 'people', or COCO-17). Wins over MediaPipe.
        labels: garment label image of the photo's size (0 background, 1 skin, 2 face, 3 hair,
            4 upper, 5 lower, 6 shoes). Wins over the garment parser.
        person: which person, when the photo holds several: an index into them left to right
            (0, 1, ...) or a box x0,y0,x1,y1 in the photo's pixels; None: MediaPipe's choice
            (the warning lists the people found). Not with --keypoints (they say who).
        models: folder of the completion models; None: the shipped ones.
        completion: how the texture and segmentation are completed: 'guided' (the default:
            the networks' labels with the long-sleeve and hair rules of
            :mod:`diffav.completion.guided`, the photo brought per garment to the networks'
            brightness, and the structural prior's colours), 'model' (the networks as they
            are), 'learned' (the structural prior corrected by the texture_residual network,
            :mod:`diffav.completion.residual`; off by default), or a
            baseline through the very same job: 'mirror' (the body's 3D reflections), 'telea'
            (inpainting in UV), 'mean-part' (each body part's mean colour, majority label) or
            'prior' (the structural prior on the networks' segmentation: same-label 3D mirror,
            nearest seen same-label texel, the label's median). The displacement network always
            predicts the clothing from the segmentation chosen.
        parser: garment parser weights (.safetensors); None: the shipped one, if any.
        focal_px: focal length in pixels of the original photo; None: EXIF, else focal_35mm.
        focal_35mm: 35 mm-equivalent focal length used when the photo has no EXIF focal. 42 mm:
            the middle, in log focal length, of phones' main cameras (24-28 mm) and 50-85 mm
            lenses, and on the validation seed (31, 3 photos as a user) the best of 36, 42 and
            50 mm (fitted / true hip depth 0.94-1.01 with the height prior, 1.09-1.14 at 50 mm).
            The synthetic photos are all 40 degrees (42 mm) wide, so this suits them best; one
            photo does not tell its focal length (see diffav.photo.fit).
        max_side: the job works on the photo scaled to at most this many pixels.
        refine: optimise a small camera/pose correction, the outline (per-vertex) and the seen texels against the photo.
        refine_iters: refinement iterations of the pose, camera and clothing thickness.
        refine_surface_iters: refinement iterations of the per-vertex surface (0: none).
        keypoint_iters: keypoint-fit iterations (pose, shape, camera).
        silhouette_iters: differentiable-silhouette iterations (0: keypoints only).
        silhouette_res: long side of the silhouette renders, pixels.
        texture_size: side of the exported texture, texels.
        views: turntable frames (0: none).
        turntable_res: size of the turntable frames and the report's novel views, pixels.
        spp: path-tracing samples per pixel of the re-render and the animations.
        repose: animate the avatar into a pose: a pose file (a fit.json, JSON with 'pose' or
            'frames', or an MPFB2 pose), one of Anny's shipped poses by name ('t-pose'), or 'walk'
            (Anny's shipped MPFB2 walk cycle, in place; a procedural walk if anny ships none); None:
            no reposing animation.
        reshape: phenotype changes to animate, e.g. 'weight=0.9,height=0.3'; None: none.
        glb_pose: the pose avatar.glb's scene stands in: 'fitted' (the photo's pose) or 'rest'
            (Anny's rest pose, arms at about 45 degrees: what a rigger or game engine expects).
            The skeleton, skin and clips are the same either way.
        animation: animation format: gif or mp4 (mp4 needs diffav[video]).
        progress: show a progress bar.
        torch_threads: torch's intra-op threads in every stage (None: torch's default, one per
            core). One by default: the job's tensors are small, and on 2 cores torch's second
            thread spins after each op while Dr.Jit renders on the same cores; with the machine
            busy, the completion networks took 1.7-5.0 s on two threads and 0.1-0.2 s on one
            (the same output).
    """

    photo: str = ""
    out: str = "avatar_out"
    mask: str | None = None
    keypoints: str | None = None
    labels: str | None = None
    person: str | None = None
    models: str | None = None
    # guided, not the bare networks: on 20 held-out photos as a user (bench_novel_views, seed 31)
    # it ties them on unseen-view PSNR (12.48 vs 12.49 dB), wins on garment colour (ΔE00 9.8 vs
    # 11.4) and consistency, and keeps every long sleeve (8/8 vs 5/8); the networks' backs are
    # pastel smudges on real photos.
    completion: str = "guided"
    parser: str | None = None
    focal_px: float | None = None
    focal_35mm: float = 42.0
    max_side: int = 1024
    refine: bool = False
    refine_iters: int = 25
    refine_surface_iters: int = 40
    keypoint_iters: int = 200
    silhouette_iters: int = 40
    silhouette_res: int = 160
    texture_size: int = 512
    views: int = 24
    turntable_res: int = 256
    spp: int = 16
    repose: str | None = None
    reshape: str | None = None
    glb_pose: Literal["fitted", "rest"] = "fitted"
    animation: str = "gif"
    progress: bool = True
    torch_threads: int | None = 1

    def validate(self) -> PhotoAvatarConfig:
        if not self.photo:
            raise InputError("give the photo: diffav avatar PHOTO --out DIR")
        if self.glb_pose not in ("fitted", "rest"):
            raise InputError(f"--glb-pose {self.glb_pose!r}: choose fitted or rest")
        for name in ("max_side", "texture_size", "turntable_res", "spp", "silhouette_res"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
        if self.torch_threads is not None and (isinstance(self.torch_threads, bool) or not isinstance(self.torch_threads, int) or self.torch_threads <= 0):
            raise InputError(f"--torch-threads must be a positive integer, got {self.torch_threads!r}")
        for name in ("refine_iters", "refine_surface_iters", "keypoint_iters", "silhouette_iters", "views"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(f"--{name.replace('_', '-')} must be a non-negative integer, got {v!r}")
        if self.max_side < 128:
            raise InputError(f"--max-side must be at least 128 pixels, got {self.max_side}")
        if self.focal_px is not None and not (math.isfinite(self.focal_px) and self.focal_px > 0):
            raise InputError(f"--focal-px must be a positive number, got {self.focal_px}")
        if not (math.isfinite(self.focal_35mm) and 5.0 <= self.focal_35mm <= 2000.0):
            raise InputError(f"--focal-35mm must be in [5, 2000] mm, got {self.focal_35mm}")
        if self.completion not in LEARNT_COMPLETIONS:
            from diffav.completion.baselines import COMPLETIONS, completion_name

            try:
                completion_name(self.completion)
            except InputError:
                choices = ", ".join([*LEARNT_COMPLETIONS, *(c.replace("_", "-") for c in COMPLETIONS)])
                raise InputError(f"--completion must be one of {choices}, got {self.completion!r}") from None
        if self.animation not in ("gif", "mp4"):
            raise InputError(f"--animation must be gif or mp4, got {self.animation!r}")

        parse_person(self.person)
        return self


class Stages:
    """Times the stages and moves a progress bar."""

    def __init__(self, progress: bool, total: int, desc: str = "avatar", torch_threads: int | None = None):
        from tqdm import tqdm

        self.seconds: dict[str, float] = {}
        self.bar = tqdm(total=total, desc=desc, unit="stage", disable=not progress)
        self.torch_threads = torch_threads

    def run(self, name: str, fn, *args, **kwargs):
        from diffav.fit.loop import torch_threads

        self.bar.set_postfix_str(name)
        t0 = time.perf_counter()
        with torch_threads(self.torch_threads):
            result = fn(*args, **kwargs)
        self.seconds[name] = round(self.seconds.get(name, 0.0) + time.perf_counter() - t0, 3)
        self.bar.update(1)
        return result

    def close(self):
        self.bar.close()


# ------------------------------------------------------------------------------ stages


def gather_evidence(photo, cfg: PhotoAvatarConfig, during=None):
    """Mask, keypoints and labels: the user's files first, the photo's alpha next, MediaPipe
    for whatever is still missing.

    Args:
        during: called (no arguments, on this thread) once the user's files are read, while
            MediaPipe runs on a second thread (its graph releases the GIL): the avatar job
            loads the body and the models then, mostly imports on one core, and so hides most
            of the detection. Its errors come first; then MediaPipe's ("no person found").
    """
    from diffav.photo.detect import detect_person, mediapipe_available

    warnings: list[str] = []
    sources: dict[str, str] = {}
    mask = kp = world = world_vis = None
    if cfg.mask:
        mask, sources["mask"] = load_mask(cfg.mask, photo), "user"
    elif photo.alpha is not None:
        mask, sources["mask"] = photo.alpha > 0.5, "alpha"
    if cfg.keypoints:
        kp, w = load_keypoints(cfg.keypoints, photo)
        warnings += w
        sources["keypoints"] = "user"
    labels = None
    if cfg.labels:
        labels, sources["labels"] = load_labels(cfg.labels, photo), "user"
    during = during or (lambda: None)

    if cfg.person is not None and kp is not None:
        raise InputError(f"{cfg.keypoints}: --person picks among the people MediaPipe finds; the --keypoints file already says who")
    if mask is None or kp is None:
        need = " and ".join(n for n, v in (("a person mask", mask), ("keypoints", kp)) if v is None)
        if not mediapipe_available():  # also imports MediaPipe here: the second thread imports nothing

            raise MissingDependencyError(
                f"{photo.path}: finding {need} needs MediaPipe: pip install 'diffav[photo]' (mediapipe==0.10.14), "
                f"or give --mask and --keypoints"
            )
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffav-mediapipe") as pool:
            found = pool.submit(detect_person, photo.srgb8, need, mask=mask is None,
                                person=person_in_working_pixels(parse_person(cfg.person), photo), where=photo.path)
            during()
            det = found.result()
        if not det.found and kp is None:
            raise InputError(f"{photo.path}: no person found (MediaPipe found no body in the photo)")
        warnings += people_warnings(det.people, det.person, photo)
        if kp is None:
            kp, sources["keypoints"] = det.keypoints, "mediapipe"
            if det.world_landmarks is not None:  # the same person's, for a depth term (issue 23)
                world, world_vis = det.world_landmarks, det.world_visibility
        if mask is None:
            mask, sources["mask"] = det.mask, "mediapipe"
    else:
        during()
    mask, w = largest_person(mask, kp, photo.scale)
    warnings += w + hidden_warnings(mask, kp, photo)
    cut = check_person(mask, kp, photo)
    if cut:
        warnings.append(f"{photo.path}: the person is cut off by the frame ({', '.join(cut)}); going on, the missing parts come from the completion")
    for w in warnings:
        log.warning("%s", w)
    return PersonEvidence(mask, kp, labels, sources, warnings, cut, world, world_vis)


def intrinsics_for(photo, cfg: PhotoAvatarConfig) -> tuple[np.ndarray, dict]:
    """(3, 3) K at the working size, and where the focal length came from."""
    if cfg.focal_px is not None:
        f, src = cfg.focal_px * photo.scale, "user (--focal-px)"
    elif photo.focal_35mm is not None:
        f, src = default_focal_px(photo, photo.focal_35mm), f"EXIF 35 mm-equivalent {photo.focal_35mm:g} mm"
    else:
        f, src = default_focal_px(photo, cfg.focal_35mm), f"default 35 mm-equivalent {cfg.focal_35mm:g} mm"
    K = np.array([[f, 0, (photo.width - 1) / 2], [0, f, (photo.height - 1) / 2], [0, 0, 1.0]])
    return K, {"focal_px_working": f, "focal_px": f / photo.scale, "source": src}


def garment_labels(photo, evidence, cfg: PhotoAvatarConfig, body, fit):
    """(H, W) int labels per pixel and their source: the user's, the parser's, or the fitted
    body's part prior (skin, face, upper, lower, shoes by body part) when there is no parser."""
    if evidence.labels is not None:
        return evidence.labels, "user"
    from diffav.nn.parser import GarmentParser, shipped_parser_path

    path = Path(cfg.parser) if cfg.parser else shipped_parser_path()
    if cfg.parser or path.is_file():
        parser = GarmentParser.load(path)
        return parser.parse(photo.srgb, evidence.mask), f"parser ({path.name})"
    from diffav.photo.fit import body_surface
    from diffav.uv.textures import garment_face_labels

    surf = body_surface(fit.clothed_vertices, body, fit.camera)
    face_lab = garment_face_labels(body)
    lab = np.where(surf.mask, face_lab[np.maximum(surf.face, 0)], 0).astype(np.int32)
    return np.where(evidence.mask, lab, 0), "body-part prior (no garment parser found)"


@dataclass
class CompletionInputs:
    """What the job makes of a photo for the completion (the stages after the detection).

    Attributes:
        focal: the focal length and its source (:func:`intrinsics_for`). fit: the
            :class:`~diffav.photo.fit.BodyFit`. labels: (H, W) int garment labels per pixel, and
            label_source where they came from. partial: the
            :class:`~diffav.photo.partial.PhotoPartial` maps at the requested UV resolution.
    """

    focal: dict
    fit: object
    labels: np.ndarray
    label_source: str
    partial: object


def completion_inputs(photo, evidence, cfg: PhotoAvatarConfig, body, uv_res: int, fit_config=None, run=None) -> CompletionInputs:
    """Fit, garment labels and partial maps of a photo whose person was found (``evidence``,
    :func:`gather_evidence`): the job's stages between the detection and the completion, also
    what the product dataset (:mod:`diffav.data.dataset.product`) trains the completion on.

    Args:
        uv_res: side of the partial maps (the completion models' UV resolution).
        fit_config: a :class:`~diffav.photo.fit.FitConfig` overriding ``cfg``'s iteration counts.
        run: ``run(name, fn, *args)`` runs a stage (:meth:`Stages.run` times it); None calls it.
    """
    from diffav.photo.fit import FitConfig, fit_body

    run = run or (lambda _name, fn, *a, **k: fn(*a, **k))
    K, focal = intrinsics_for(photo, cfg)
    fcfg = fit_config or FitConfig(keypoint_iters=cfg.keypoint_iters, silhouette_iters=cfg.silhouette_iters,
                                   silhouette_res=cfg.silhouette_res)
    fit = run("fit", fit_body, body, evidence.keypoints, K, photo.width, photo.height, evidence.mask, evidence.cut_off, fcfg)
    labels, label_source = run("labels", garment_labels, photo, evidence, cfg, body, fit)
    partial = run("partial maps", photo_partial_maps, photo.srgb, evidence.mask, body, fit.clothed_vertices, fit.camera, uv_res, labels)
    return CompletionInputs(focal, fit, labels, label_source, partial)


def complete_maps(completer, partial, method: str = "model"):
    """The completed maps (a :class:`~diffav.completion.model.Completion`) by ``method`` (see
    :attr:`PhotoAvatarConfig.completion`): the networks, or a baseline's texture and
    segmentation with the displacement network run on that segmentation."""
    import torch

    tex = torch.from_numpy(partial.texture).permute(2, 0, 1).contiguous()
    vis = torch.from_numpy(partial.visibility.astype(np.float32))
    seg = torch.from_numpy(partial.segmentation)
    if method == "model":
        return completer.complete(tex, vis, seg, source="photo")
    if method == "learned":
        from diffav.completion.model import shipped_models_dir
        from diffav.completion.residual import (
            RESIDUAL_FILE,
            learned_completion,
            load_residual_model,
        )

        model = load_residual_model()
        if model is None:
            raise InputError(f"--completion learned needs {shipped_models_dir() / RESIDUAL_FILE}, which is not there")
        return learned_completion(completer, model, tex, vis, seg, source="photo")
    if method == "guided":
        from diffav.completion.guided import guided_completion
        from diffav.completion.model import numpy_hwc

        # Its displacement comes from the guided labels (with_maps), not from the networks'.
        net = completer.complete(tex, vis, seg, source="photo", displacement=False)
        t, s, gain = guided_completion(numpy_hwc(net.texture), net.segmentation.numpy(), partial.texture, partial.segmentation,
                                       partial.visibility, completer.ctx)
        return completer.with_maps(torch.from_numpy(t).permute(2, 0, 1).contiguous(), torch.from_numpy(s), photo_gain=gain)
    from diffav.completion.baselines import complete_with, completion_name

    name = completion_name(method)
    # The prior is built on the networks' segmentation (that is its design); the other
    # baselines fill the labels their own way, as in `diffav eval completion`, so the networks
    # do not run for them (the displacement network runs in with_maps).
    given = completer.complete(tex, vis, seg, source="photo", displacement=False).segmentation.numpy() if name == "prior" else None
    t, s = complete_with(name, tex.numpy(), partial.visibility, partial.segmentation, completer.ctx, segmentation=given)
    return completer.with_maps(torch.from_numpy(np.clip(t, 0, 1).astype(np.float32)), torch.from_numpy(s))


def garment_consistency_of(avatar, completion, partial, ctx) -> dict:
    """The garment-consistency score (:func:`diffav.completion.consistency.garment_consistency`)
    of the avatar's final texture (photo colours and refinement included), area-resized to the
    completion's UV resolution, where the seen texels and the labels are known."""
    import cv2

    from diffav.completion.consistency import garment_consistency

    r = ctx.resolution
    tex = cv2.resize(np.asarray(avatar.texture, np.float32), (r, r), interpolation=cv2.INTER_AREA)
    return garment_consistency(np.clip(tex, 0, 1), completion.segmentation.cpu().numpy(), partial.visibility > 0.5, ctx.layout)


def photo_texture(avatar, photo, mask, body, fit, completion=None):
    """The avatar with the photo's own colours on the texels it sees, at the export texture's
    resolution (the completion works at its UV resolution, far coarser than most photos); when the
    ``completion`` carries a ``photo_gain`` (``--completion guided``), those colours get the
    exposure the completion gave them."""
    from dataclasses import replace

    # Through the avatar's own (clothed) surface, so that its re-render lines up with the photo.
    hi = photo_partial_maps(photo.srgb, mask, body, avatar.vertices, fit.camera, avatar.texture.shape[0])
    if completion is not None and completion.photo_gain is not None:
        from diffav.completion.guided import apply_gain, gain_map

        gain = gain_map(completion.photo_gain, completion.segmentation.cpu().numpy(), hi.texture.shape[0])
        hi = replace(hi, texture=np.where(hi.visibility[..., None], apply_gain(hi.texture, gain), 0.0).astype(np.float32))
    return replace(avatar, texture=composite_visible(avatar.texture, hi))


def write_outputs(out: Path, avatar, completion, partial, fit_info: dict, repose: str | None = None, glb_pose: str = "fitted") -> dict:
    """The avatar folder's files; avatar.glb is rigged, with the walk (and ``repose``, a pose
    file) as animation clips, its scene in the fitted pose or (``glb_pose='rest'``) Anny's rest pose."""
    from diffav.anim.clips import avatar_clips
    from diffav.avatar.export import export_glb, export_obj
    from diffav.body import default_body
    from diffav.completion.model import numpy_hwc

    body = default_body()
    clips = avatar_clips(body, avatar.pose, avatar.shape, repose)
    paths = {"glb": export_glb(avatar, out / "avatar.glb", body, clips, rest_pose=glb_pose == "rest")}
    paths.update({f"obj_{k}" if k != "obj" else "obj": v for k, v in export_obj(avatar, out / "avatar.obj").items()})
    paths["texture"] = write_png(out / "texture.png", numpy_hwc(completion.texture))
    paths["segmentation"] = write_png(out / "segmentation.png", completion.segmentation.cpu().numpy().astype(np.uint8))
    d = numpy_hwc(completion.displacement)
    paths["displacement"] = write_exr(out / "displacement.exr", {"disp.T": d[..., 0], "disp.B": d[..., 1], "disp.N": d[..., 2]})
    paths["partial_texture"] = write_png(out / "partial_texture.png", partial.texture)
    # What the completion saw, kept so that `diffav edit` can take garments out and complete again.
    paths["partial_segmentation"] = write_png(out / "partial_segmentation.png", np.asarray(partial.segmentation).astype(np.uint8))
    paths["visibility"] = write_png(out / "visibility.png", (np.asarray(partial.visibility) > 0.5).astype(np.uint8) * 255)
    paths["fit"] = write_json(out / "fit.json", json_safe(fit_info))
    return paths


def fit_record(body, photo, fit, evidence, focal: dict) -> dict:
    """fit.json: the camera (OpenCV, the original photo's pixels), pose, shape, keypoints (and
    MediaPipe's 3D world landmarks when it found the keypoints)."""
    from diffav.body.anny_body import PHENOTYPES

    w, h = photo.original_size
    cam = fit.camera.resized(w, h) if (w, h) != (fit.camera.width, fit.camera.height) else fit.camera
    cam.K[1, 1] = cam.K[0, 0]
    kp = evidence.keypoints.copy()
    kp[:, :2] /= photo.scale
    proj, _ = cam.project(fit.joints.astype(np.float64))
    world = None
    if evidence.world_landmarks is not None:
        world = {"names": list(MEDIAPIPE_LANDMARK_NAMES), "frame": WORLD_FRAME,
                 "xyz": np.round(evidence.world_landmarks.astype(np.float64), 4).tolist(),
                 "visibility": np.round(evidence.world_visibility.astype(np.float64), 3).tolist()}
    return {
        "format": "diffav-photo-fit-1",
        "photo": photo.path,
        "camera": cam.to_dict(),
        "focal": focal,
        "body": "anny",
        "pose": np.round(fit.pose.astype(np.float64), 6).tolist(),
        "pose_convention": "Anny axis-angle per bone (radians, Anny axes, order in 'bones'); pose[0] is the global "
                           "orientation in the diffav world frame (Y up, facing +Z); no translation: the camera places the body",
        "bones": list(body.bone_names),
        "shape": {k: float(v) for k, v in zip(PHENOTYPES, fit.shape)},
        "keypoints": {"names": list(KEYPOINT_NAMES), "input": np.round(kp, 2).tolist(), "fitted": np.round(proj, 2).tolist()},
        "world_landmarks": world,
        "sources": evidence.sources,
        "metrics": fit.metrics,
    }


# ------------------------------------------------------------------------------ the job


@dataclass
class PhotoAvatarResult:
    """One run of the job, in memory (what its files hold, and what they were made from).

    Attributes:
        report: what ``report.json`` holds (without its report.png entries when the job was asked
            not to write the report).
        photo: the :class:`~diffav.photo.inputs.Photo` at working size. evidence: the person's
            :class:`~diffav.photo.inputs.PersonEvidence`. focal: the focal length and its source.
        fit: the :class:`~diffav.photo.fit.BodyFit` (refined with ``--refine``).
        partial, label_source, completion, completer: the partial maps, where the garment labels
            came from, the completed maps and the models that completed them.
        avatar: the final :class:`~diffav.avatar.assemble.Avatar`. rerender: the check from the
            photo's camera before refinement; refined: the refinement's result, or None.
        outputs: the files written, by kind.
    """

    report: dict
    photo: object
    evidence: object
    focal: dict
    fit: object
    partial: object
    label_source: str
    completion: object
    completer: object
    avatar: object
    rerender: dict
    refined: object
    outputs: dict


def run_photo_avatar(cfg: PhotoAvatarConfig, fit_config=None) -> dict:
    """Run the job (see the module docstring); returns the report (also ``report.json``).

    Args:
        fit_config: a :class:`~diffav.photo.fit.FitConfig` overriding the iteration counts of
            ``cfg`` (tests and benchmarks).

    Raises:
        InputError: bad options or input files (checked before anything is written).
        MissingDependencyError: the photo needs MediaPipe and it is not installed.
    """
    return photo_avatar(cfg, fit_config).report


def photo_avatar(cfg: PhotoAvatarConfig, fit_config=None, completer=None, report: bool = True) -> PhotoAvatarResult:
    """:func:`run_photo_avatar`, returning everything it made.

    Args:
        completer: the completion models, already loaded (the demo checks them before it writes
            its photo); None: loaded from ``cfg.models``.
        report: write ``report.json`` and ``report.png``; the demo writes its own, which holds
            this one.
    """
    t_start = time.perf_counter()
    cfg.validate()
    check_writable_dir(cfg.out)
    # Read before torch, Mitsuba and the body load and before the bar is drawn: a bad --out or
    # photo is one line within a second or two, not after the ~30 s of a cold start.
    t0 = time.perf_counter()
    photo = load_photo(cfg.photo, cfg.max_side)
    t_photo = time.perf_counter() - t0
    if cfg.repose and cfg.repose != "walk":
        from diffav.photo.animate import load_pose_frames

        load_pose_frames(cfg.repose, None)  # a bad pose file fails now, before the work
    if cfg.reshape:
        from diffav.photo.animate import parse_reshape

        parse_reshape(cfg.reshape)
    from diffav.avatar.assemble import assemble_avatar, avatar_render_mesh
    from diffav.body import default_body
    from diffav.completion.model import Completer, shipped_models_dir

    st = Stages(cfg.progress, 12 + bool(cfg.refine) + bool(report), torch_threads=cfg.torch_threads)
    st.seconds["inputs"] = round(t_photo, 3)
    st.bar.update(1)
    timings: dict[str, float] = {}
    try:
        body = None

        def load():
            nonlocal body, completer
            t0 = time.perf_counter()
            set_backend()
            body = default_body()
            if completer is None:
                completer = Completer.load(Path(cfg.models) if cfg.models else shipped_models_dir())
            timings["load"] = round(time.perf_counter() - t0, 3)

        # The load runs while MediaPipe detects (see gather_evidence): "detect" is the time the
        # detection adds to the job beyond the load.
        evidence = st.run("detect", gather_evidence, photo, cfg, load)
        st.seconds["detect"] = round(max(0.0, st.seconds["detect"] - timings["load"]), 3)
        out = ensure_writable_dir(cfg.out)
        ci = completion_inputs(photo, evidence, cfg, body, completer.uv_res, fit_config, st.run)
        focal, fit, label_source, partial = ci.focal, ci.fit, ci.label_source, ci.partial
        completion = st.run("completion", complete_maps, completer, partial, cfg.completion)
        avatar = st.run("assemble", assemble_avatar, body, completion, shape=fit.shape, pose=fit.pose, texture_size=cfg.texture_size)
        avatar = st.run("photo texture", photo_texture, avatar, photo, evidence.mask, body, fit, completion)
        mesh, _ = avatar_render_mesh(avatar)
        rerender = st.run("re-render", rerender_flat, mesh, fit.camera, photo.srgb, evidence.mask, cfg.spp)
        refined = None
        if cfg.refine:
            from diffav.photo.refine import RefineConfig, refine_avatar

            refined = st.run("refine", refine_avatar, avatar, partial, photo, evidence.mask, fit, body,
                             RefineConfig(iters=cfg.refine_iters, surface_iters=cfg.refine_surface_iters), cfg.spp)
            avatar, fit = refined.avatar, refined.fit
            mesh, _ = avatar_render_mesh(avatar)
        consistency = st.run("consistency", garment_consistency_of, avatar, completion, partial, completer.ctx)
        outputs = st.run("export", write_outputs, out, avatar, completion, partial, fit_record(body, photo, fit, evidence, focal), cfg.repose, cfg.glb_pose)
        from diffav.photo.animate import AvatarFilm, animations

        def animate():
            # One scene of the avatar for the turntable and the report's novel views (same size
            # and spp): a second build cost about as much as one of their frames.
            film = AvatarFilm(avatar, cfg.turntable_res, cfg.spp) if cfg.views > 0 and report else None
            return animations(out, body, avatar, cfg, film), film

        paths, film = st.run("animations", animate)
        outputs.update(paths)
        timings.update(st.seconds)

        if report:
            rep = st.run("report", write_report, out, cfg, photo, evidence, fit, partial, label_source, focal, completion, completer,
                         rerender, refined, avatar, outputs, timings, t_start, consistency, film)
        else:
            rep = build_report(out, cfg, photo, evidence, fit, partial, label_source, focal, completer, rerender, refined, outputs, timings,
                               consistency)
            rep["timings_s"]["total"] = round(time.perf_counter() - t_start, 3)
    finally:
        st.close()
    return PhotoAvatarResult(rep, photo, evidence, focal, fit, partial, label_source, completion, completer, avatar, rerender,
                             refined, outputs)


def format_summary(report: dict) -> str:
    m = report["metrics"]
    rr = m["rerender"]
    line = (f"avatar: fit keypoint error {m['fit']['keypoint_error_px']:.1f} px, silhouette IoU {m['fit']['silhouette_iou']:.3f}; "
            f"re-render PSNR {rr['psnr']:.1f} dB, SSIM {rr['ssim']:.3f}")
    if m.get("refined"):
        line += f" -> refined {m['refined']['psnr']:.1f} dB, SSIM {m['refined']['ssim']:.3f}"
    gc = m.get("garment_consistency") or {}
    if gc.get("worst_delta_e"):
        w, s = gc["worst_delta_e"], gc["worst_spread"]
        line += (f"; unseen vs seen colour (no ground truth): worst ΔE {w['value']:.1f} ({w['label']}), "
                 f"spread {s['value']:.2f} ({s['label']})")
    line += f"; {report['timings_s']['total']:.1f} s -> {report['out']}"
    for w in report.get("warnings", []):
        line += f"\nwarning: {w}"
    return line
