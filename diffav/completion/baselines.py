"""Non-learnt ways to complete a partial UV map, to measure the completion networks against.

Texture (3, R, R) in [0, 1] and label (R, R) baselines, all pure numpy functions (torch tensors
are accepted and converted):

- Telea inpainting (OpenCV): diffuses the seen colours into the unseen texels of the UV image,
  blind to the body (it fills across UV islands and seams);
- mirror fill: the body's 3D front/back and left/right reflections (:mod:`diffav.uv.mirror`),
  then the nearest filled texel in UV for what no mirror saw;
- per body part: the mean colour (majority label) of the part's seen texels;
- the structural prior (:mod:`diffav.completion.prior`): the same-label 3D mirror, else the
  nearest seen texel of the same label, else the label's median colour;

:func:`complete_with` runs any of them by name (texture and segmentation together), and
:class:`MeanDisplacement`, the average training displacement of each garment label at each
texel. A texel counts as seen when it is visible and on the layout (corrupted IUV can mark texels
in the gutter visible); for labels it must also carry a label other than background, as in
:func:`diffav.completion.stages.segmentation_input`. Seen texels always keep their values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.completion.context import UVContext
from diffav.completion.methods import BASELINE_COMPLETIONS
from diffav.completion.prior import NO_EVIDENCE_GREY, structural_prior
from diffav.completion.stages import colors_to_labels
from diffav.errors import InputError
from diffav.io.atomic import atomic_path
from diffav.uv.mirror import mirror_fill
from diffav.uv.raster import nearest_valid

# The label an unseen texel gets when no label was seen: skin covers most bodies' extremities.
NO_EVIDENCE_LABEL = 1


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _mask(x, shape: tuple[int, int], what: str) -> np.ndarray:
    """(R, R), (1, R, R) 0/1 or bool -> (R, R) bool."""
    m = _np(x)
    if m.ndim == 3 and m.shape[0] == 1:
        m = m[0]
    if m.shape != shape:
        raise ValueError(f"{what} must be {shape}, got {m.shape}")
    return m > 0.5 if m.dtype != bool else m


def _texture(x) -> np.ndarray:
    t = _np(x).astype(np.float32)
    if t.ndim != 3 or t.shape[0] != 3:
        raise ValueError(f"texture must be (3, R, R), got {t.shape}")
    return t


def _labels(x) -> np.ndarray:
    lab = _np(x)
    if lab.ndim != 2:
        raise ValueError(f"labels must be (R, R), got {lab.shape}")
    return lab.astype(np.int64)


def seen_texels(visible, layout, labels=None) -> np.ndarray:
    """(R, R) bool: visible, on the layout and (with labels (R, R)) not labelled background."""
    layout = np.asarray(layout, bool)
    seen = _mask(visible, layout.shape, "visible") & layout
    if labels is not None:
        seen &= _labels(labels) > 0
    return seen


# ------------------------------------------------------------------------------ Telea

def telea_fill(texture, visible, layout, radius: int = 3) -> np.ndarray:
    """Telea inpainting (cv2.INPAINT_TELEA, on 8-bit colours) of the unseen layout texels.

    Args:
        texture: (3, R, R) float in [0, 1].
        visible: (R, R) or (1, R, R) bool / 0-1 seen texels.
        layout: (R, R) bool texels of the body's UV layout.
        radius: inpainting neighbourhood, texels.

    Returns:
        (3, R, R) float32: seen texels keep their values exactly, unseen layout texels are
        inpainted, texels off the layout are returned as given.

    Every texel that is not seen, the gutter included, is inside the inpainting domain: were the
    gutter left as known pixels, its black would bleed into the body's colours.
    """
    import cv2

    tex = _texture(texture)
    layout = np.asarray(layout, bool)
    seen = seen_texels(visible, layout)
    out = tex.copy()
    fill = layout & ~seen
    if not seen.any():
        out[:, fill] = NO_EVIDENCE_GREY
        return out
    img = (np.clip(tex.transpose(1, 2, 0), 0, 1) * 255 + 0.5).astype(np.uint8)
    painted = cv2.inpaint(np.ascontiguousarray(img), (~seen).astype(np.uint8), float(radius), cv2.INPAINT_TELEA)
    out[:, fill] = painted.transpose(2, 0, 1)[:, fill].astype(np.float32) / 255.0
    return out


def telea_fill_labels(labels, visible, ctx: UVContext, radius: int = 3) -> np.ndarray:
    """Telea inpainting of the label colours, discretised back to the nearest label colour.

    labels (R, R) int, visible (R, R) -> (R, R) int64: seen texels keep their labels, the rest of
    the layout never takes background, off the layout is background.
    """
    import torch

    lab = _labels(labels)
    seen = seen_texels(visible, ctx.layout, lab)
    colors = ctx.palette[lab].transpose(2, 0, 1)
    if not seen.any():
        return np.where(ctx.layout, NO_EVIDENCE_LABEL, 0).astype(np.int64)
    filled = telea_fill(colors, seen, ctx.layout, radius)
    out = colors_to_labels(torch.from_numpy(filled)[None], ctx.palette, ctx.layout)[0].numpy()
    return np.where(seen, lab, out).astype(np.int64)


# ------------------------------------------------------------------------------ mirror

def _nearest_fill(values: np.ndarray, have: np.ndarray, layout: np.ndarray) -> np.ndarray:
    """Copy into every layout texel without a value the value of the nearest texel (in UV) that
    has one. values (C, R, R), have (R, R) bool. Copying (not blending) keeps labels labels."""
    source, _ = nearest_valid(have, None)
    todo = layout & ~have
    flat = values.reshape(values.shape[0], -1)
    out = values.copy()
    out[:, todo] = flat[:, source[todo]]
    return out


def mirror_fill_texture(texture, visible, ctx: UVContext, max_distance: float = 0.04) -> np.ndarray:
    """Unseen texels take the colour of their 3D mirror (front/back, then left/right, then both;
    :func:`diffav.uv.mirror.mirror_fill`), and texels no mirror saw that of the nearest filled
    texel in UV (:func:`diffav.uv.raster.nearest_valid`: a copy, as for labels, rather than a
    Telea blend, so the baseline stays "reuse what was seen").

    texture (3, R, R) in [0, 1], visible (R, R) -> (3, R, R) float32; seen texels unchanged,
    texels off the layout as given.
    """
    tex = _texture(texture)
    seen = seen_texels(visible, ctx.layout)
    if not seen.any():
        out = tex.copy()
        out[:, ctx.layout] = NO_EVIDENCE_GREY
        return out
    filled, got = mirror_fill(np.where(seen, tex, 0).astype(np.float32), seen.astype(np.float32), ctx.mirror, max_distance)
    have = (got[0] > 0.5) & ctx.layout
    out = _nearest_fill(np.where(ctx.layout, filled, tex).astype(np.float32), have, ctx.layout)
    out[:, seen] = tex[:, seen]
    return out


def mirror_fill_labels(labels, visible, ctx: UVContext, max_distance: float = 0.04) -> np.ndarray:
    """:func:`mirror_fill_texture` for labels: (R, R) int, visible (R, R) -> (R, R) int64,
    background off the layout."""
    lab = _labels(labels)
    seen = seen_texels(visible, ctx.layout, lab)
    if not seen.any():
        return np.where(ctx.layout, NO_EVIDENCE_LABEL, 0).astype(np.int64)
    filled, got = mirror_fill(np.where(seen, lab, 0)[None].astype(np.float32), seen.astype(np.float32), ctx.mirror, max_distance)
    have = (got[0] > 0.5) & ctx.layout
    out = _nearest_fill(filled, have, ctx.layout)[0]
    return np.where(ctx.layout, np.rint(out), 0).astype(np.int64)


# ------------------------------------------------------------------------------ per body part

def mean_part_fill(texture, visible, ctx: UVContext) -> np.ndarray:
    """Each unseen layout texel takes the mean colour of the seen texels of its body part
    (``ctx.parts``); a part nobody saw takes the mean of all seen texels (grey when none).

    texture (3, R, R) in [0, 1], visible (R, R) -> (3, R, R) float32; seen texels unchanged,
    texels off the layout as given.
    """
    tex = _texture(texture)
    seen = seen_texels(visible, ctx.layout)
    out = tex.copy()
    overall = tex[:, seen].mean(1) if seen.any() else np.full(3, NO_EVIDENCE_GREY, np.float32)
    for part in np.unique(ctx.parts[ctx.layout]):
        in_part = ctx.layout & (ctx.parts == part)
        src = in_part & seen
        out[:, in_part & ~seen] = (tex[:, src].mean(1) if src.any() else overall)[:, None]
    return out


def _majority(values: np.ndarray, num: int) -> int:
    return int(np.bincount(values, minlength=num).argmax())


def part_majority_labels(labels, visible, ctx: UVContext) -> np.ndarray:
    """Each unseen layout texel takes the most frequent seen label of its body part; a part
    nobody saw takes the most frequent seen label overall (skin when none).

    labels (R, R) int, visible (R, R) -> (R, R) int64; seen texels unchanged, background off
    the layout.
    """
    lab = _labels(labels)
    seen = seen_texels(visible, ctx.layout, lab)
    n = ctx.num_labels
    overall = _majority(lab[seen], n) if seen.any() else NO_EVIDENCE_LABEL
    out = np.where(ctx.layout, lab, 0)
    for part in np.unique(ctx.parts[ctx.layout]):
        in_part = ctx.layout & (ctx.parts == part)
        src = in_part & seen
        out[in_part & ~seen] = _majority(lab[src], n) if src.any() else overall
    return out.astype(np.int64)


# ------------------------------------------------------------------------------ by name

# The non-learnt completions :func:`complete_with` knows, by the names the eval and the command
# line use ("mean-part" is accepted for "mean_part"); declared in a light module the command
# line reads for its choices.
COMPLETIONS: tuple[str, ...] = BASELINE_COMPLETIONS


def completion_name(name: str) -> str:
    """The canonical name of a completion (``mean-part`` -> ``mean_part``).

    Raises:
        InputError: (one line) not one of :data:`COMPLETIONS`.
    """
    key = str(name).strip().lower().replace("-", "_")
    if key == "model":
        raise InputError("'model' is the completion networks, not a baseline: complete with diffav.completion.model.Completer")
    if key not in COMPLETIONS:
        raise InputError(f"unknown completion {name!r}; choose one of {', '.join(c.replace('_', '-') for c in COMPLETIONS)}")
    return key


def complete_with(name: str, texture, visible, labels, ctx: UVContext, segmentation=None) -> tuple[np.ndarray, np.ndarray]:
    """Complete a partial texture and segmentation with the baseline ``name``.

    Args:
        name: one of :data:`COMPLETIONS` (see :func:`completion_name`).
        texture: (3, R, R) partial colours in [0, 1] (sRGB, as the networks see them).
        visible: (R, R) or (1, R, R) seen texels.
        labels: (R, R) int partial garment labels.
        ctx: the body's :class:`UVContext` at R.
        segmentation: optional (R, R) int completed labels (e.g. the networks'): returned as
            the segmentation instead of the method's own label fill, and, for "prior", the
            labels its copies respect. Without it "prior" takes the mirror label fill.

    Returns:
        (texture (3, R, R) float32, segmentation (R, R) int64), seen texels unchanged.

    Raises:
        InputError: an unknown name (one line).
    """
    key = completion_name(name)
    if key == "prior":
        tex = _texture(texture)
        seg = mirror_fill_labels(labels, visible, ctx) if segmentation is None else _labels(segmentation)
        seen = seen_texels(visible, ctx.layout)
        out = structural_prior(tex.transpose(1, 2, 0), seen, seg, ctx.mirror, ctx.layout).transpose(2, 0, 1)
        return np.ascontiguousarray(out), seg.astype(np.int64)
    fill_texture, fill_labels = {
        "telea": (lambda t, v: telea_fill(t, v, ctx.layout), telea_fill_labels),
        "mirror": (lambda t, v: mirror_fill_texture(t, v, ctx), mirror_fill_labels),
        "mean_part": (lambda t, v: mean_part_fill(t, v, ctx), part_majority_labels),
    }[key]
    seg = fill_labels(labels, visible, ctx) if segmentation is None else _labels(segmentation).astype(np.int64)
    return fill_texture(texture, visible), seg


# ------------------------------------------------------------------------------ displacement

@dataclass
class MeanDisplacement:
    """The mean ground-truth displacement of each garment label at each texel, over training
    subjects. With L labels and R the UV resolution:

    Attributes:
        texel_mean: (L, 3, R, R) float32 metres, the mean where ``texel_count`` > 0.
        texel_count: (L, R, R) int64 training subjects with that label at that texel.
        label_mean: (L, 3) float32 metres, the label's mean over all its texels (the fallback
            where a texel never had that label).
        label_count: (L,) int64 texels that mean is over (0: fall back to no displacement).
        labels: label names, in order.
    """

    texel_mean: np.ndarray
    texel_count: np.ndarray
    label_mean: np.ndarray
    label_count: np.ndarray
    labels: tuple[str, ...]

    @property
    def resolution(self) -> int:
        return int(self.texel_mean.shape[-1])

    @classmethod
    def fit(cls, pairs, labels: tuple[str, ...]) -> MeanDisplacement:
        """Fit on an iterable of (segmentation (R, R) int, displacement (3, R, R) metres), one
        pair per training subject (several views of a subject share one ground truth, so pass
        it once)."""
        n = len(labels)
        total = count = None
        for seg, disp in pairs:
            seg, disp = _labels(seg), _np(disp).astype(np.float64)
            if total is None:
                r = seg.shape[-1]
                total, count = np.zeros((n, 3, r, r)), np.zeros((n, r, r), np.int64)
            if seg.shape != count.shape[1:] or disp.shape != (3, *seg.shape):
                raise InputError(f"training maps of mixed sizes: segmentation {seg.shape}, displacement {disp.shape}, expected {count.shape[1:]}")
            if seg.min() < 0 or seg.max() >= n:
                raise InputError(f"training segmentation has label {int(seg.max())}, but the labels are 0..{n - 1}")
            onehot = seg[None] == np.arange(n)[:, None, None]  # (L, R, R)
            count += onehot
            total += onehot[:, None] * disp[None]
        if total is None:
            raise InputError("no training subjects to fit the mean displacement on")
        texel_mean = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], 0.0)
        label_count = count.sum((1, 2))
        label_mean = total.sum((2, 3)) / np.maximum(label_count, 1)[:, None]
        return cls(texel_mean.astype(np.float32), count, label_mean.astype(np.float32), label_count, tuple(labels))

    def predict(self, labels) -> np.ndarray:
        """labels (R, R) int -> (3, R, R) float32 metres; background is not displaced."""
        lab = _labels(labels)
        r = self.resolution
        if lab.shape != (r, r):
            raise InputError(f"segmentation is {lab.shape[0]}x{lab.shape[1]} but the mean displacement was fitted at {r}x{r}")
        if lab.min() < 0 or lab.max() >= len(self.labels):
            raise InputError(f"segmentation has label {int(lab.max())}, but the labels are 0..{len(self.labels) - 1}")
        rows, cols = np.indices(lab.shape)
        per_texel = self.texel_mean[lab, :, rows, cols]  # (R, R, 3)
        fallback = np.where(self.label_count[lab][..., None] > 0, self.label_mean[lab], 0.0)
        out = np.where(self.texel_count[lab, rows, cols][..., None] > 0, per_texel, fallback)
        out[lab == 0] = 0.0
        return out.transpose(2, 0, 1).astype(np.float32)

    def save(self, path: str | Path) -> Path:
        """Write an .npz atomically (no pickled objects)."""
        # a file object, so numpy does not append .npz to the temporary name
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(
                f, texel_mean=self.texel_mean, texel_count=self.texel_count, label_mean=self.label_mean,
                label_count=self.label_count, labels=np.array(self.labels, dtype=str),
            )
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> MeanDisplacement:
        """Read what :meth:`save` wrote.

        Raises:
            InputError: missing or unreadable file, missing arrays, inconsistent shapes.
        """
        import zipfile

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: mean displacement file not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("texel_mean", "texel_count", "label_mean", "label_count", "labels")}
        except KeyError as exc:
            raise InputError(f"{path}: not a mean displacement file (lacks {exc})") from None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise InputError(f"{path}: not a readable .npz ({' '.join(str(exc).split())[:120]})") from None
        tm, tc = arrays["texel_mean"], arrays["texel_count"]
        n = len(arrays["labels"])
        if tm.ndim != 4 or tm.shape[:2] != (n, 3) or tc.shape != (n, *tm.shape[2:]) or arrays["label_mean"].shape != (n, 3) or arrays["label_count"].shape != (n,):
            raise InputError(f"{path}: inconsistent mean displacement arrays (texel_mean {tm.shape}, texel_count {tc.shape}, {n} labels)")
        return cls(
            tm.astype(np.float32), tc.astype(np.int64), arrays["label_mean"].astype(np.float32),
            arrays["label_count"].astype(np.int64), tuple(str(s) for s in arrays["labels"]),
        )
