"""Train the garment parser (:mod:`diffav.nn.parser`) on synthetic renders.

The views of a built dataset (``diffav dataset build``: ``subjects/*/frontal/*/`` with
``rgb.png``, ``mask.png`` and ``segmentation.png``, the exact garment label of every pixel)
are cropped around the person once; every step draws a batch with a random scale, shift,
rotation and flip, and a strong appearance change (colour matrix, hue, gamma, contrast,
saturation, blur, noise, greyscale) so that the network learns garments from shape and layout
more than from the synthetic textures' colours. The person mask is jittered too (real masks are
imperfect). The loss is cross-entropy over the person's pixels.

Held-out views (``--test``, other subjects) are parsed the way ``diffav avatar`` parses a
photo, at their full size, and their mean IoU over the garment classes goes into the weights'
metadata and the printed summary.

    python train/train_parser.py --data DS_TRAIN --test DS_TEST --out diffav/assets/models/parser.safetensors --minutes 25
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

PRE = 144  # side of the stored crops; training crops are drawn from them at the network's size


def view_folders(root: str | Path, limit: int | None = None) -> list[Path]:
    """Folders holding rgb.png, mask.png and segmentation.png under a dataset root."""
    root = Path(root)
    out = sorted(p.parent for p in root.glob("subjects/*/*/*/segmentation.png") if (p.parent / "rgb.png").is_file())
    if not out:
        raise SystemExit(f"{root}: no views (subjects/*/*/*/ with rgb.png, mask.png, segmentation.png)")
    return out[:limit] if limit else out


def load_view(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W, 3) float sRGB, (H, W) bool mask, (H, W) int labels of a view folder."""
    from diffav.io.images import read_image, read_label_map

    rgb = read_image(folder / "rgb.png")[..., :3]
    mask = read_image(folder / "mask.png")[..., 0] > 0.5
    labels = read_label_map(folder / "segmentation.png")
    return rgb, mask & (labels > 0), labels


def precrop(folders: list[Path]) -> dict[str, np.ndarray]:
    """Every view cropped around its person to PRE x PRE (a wider margin than inference's, so
    the random crops can zoom out)."""
    import cv2

    from diffav.nn.parser import crop_box, crop_person

    rgb, mask, lab = [], [], []
    for f in folders:
        img, m, y = load_view(f)
        if not m.any():
            continue
        box = crop_box(m, margin=0.2)
        rgb.append((crop_person(img, m, box, PRE) * 255 + 0.5).astype(np.uint8))
        mask.append(crop_person(m.astype(np.uint8), m, box, PRE, cv2.INTER_NEAREST))
        lab.append(crop_person(y.astype(np.uint8), m, box, PRE, cv2.INTER_NEAREST))
    return {"rgb": np.stack(rgb), "mask": np.stack(mask), "labels": np.stack(lab)}


def augment_colour(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Strong appearance change of an (S, S, 3) float image in [0, 1]."""
    import cv2

    x = img
    if rng.random() < 0.3:
        x = x[..., rng.permutation(3)]
    M = np.eye(3) + rng.normal(0, 0.15, (3, 3))
    x = x @ M.T
    grey = x.mean(-1, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.0, 1.6)  # saturation
    x = (x - 0.5) * rng.uniform(0.6, 1.4) + 0.5 + rng.uniform(-0.2, 0.2)  # contrast, brightness
    x = np.clip(x, 0.0, 1.0) ** rng.uniform(0.6, 1.6)
    if rng.random() < 0.1:
        x = np.repeat(x.mean(-1, keepdims=True), 3, -1)
    if rng.random() < 0.4:
        x = cv2.GaussianBlur(x.astype(np.float32), (0, 0), sigmaX=rng.uniform(0.3, 1.2))
    x = x + rng.normal(0, rng.uniform(0.0, 0.04), x.shape)
    return np.clip(x, 0.0, 1.0).astype(np.float32)


def batch(data: dict, idx: np.ndarray, size: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """A training batch: ((B, 4, S, S) inputs, (B, S, S) int64 labels, -1 off the person)."""
    import cv2

    xs, ys = [], []
    for i in idx:
        scale = size / PRE * rng.uniform(0.85, 1.2)
        ang = rng.uniform(-10, 10)
        M = cv2.getRotationMatrix2D((PRE / 2, PRE / 2), ang, scale)
        M[:, 2] += (size - PRE) / 2 + rng.uniform(-0.08, 0.08, 2) * size
        rgb = cv2.warpAffine(data["rgb"][i], M, (size, size), flags=cv2.INTER_LINEAR, borderValue=0).astype(np.float32) / 255.0
        m = cv2.warpAffine(data["mask"][i], M, (size, size), flags=cv2.INTER_NEAREST, borderValue=0)
        y = cv2.warpAffine(data["labels"][i], M, (size, size), flags=cv2.INTER_NEAREST, borderValue=0).astype(np.int64)
        if rng.random() < 0.5:  # garment classes have no left or right
            rgb, m, y = rgb[:, ::-1], m[:, ::-1], y[:, ::-1]
        k = int(rng.integers(0, 3))
        noisy = m.astype(np.uint8)
        if k:
            op = cv2.erode if rng.random() < 0.5 else cv2.dilate
            noisy = op(noisy, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
        rgb = augment_colour(rgb, rng) * (noisy[..., None] > 0)
        xs.append(np.concatenate([rgb, noisy[..., None].astype(np.float32)], -1))
        ys.append(np.where(m > 0, y, -1))
    x = torch.from_numpy(np.ascontiguousarray(np.stack(xs))).permute(0, 3, 1, 2).float()
    return x, torch.from_numpy(np.ascontiguousarray(np.stack(ys)))


def evaluate(parser, folders: list[Path]) -> dict:
    """Mean IoU over the garment classes of held-out views, parsed as photos are (each class's
    intersection and union summed over all views' person pixels), and the mean of per-view mIoUs."""
    from diffav.core.labels import GARMENT_LABELS
    from diffav.nn.parser import miou

    inter = np.zeros(len(GARMENT_LABELS))
    union = np.zeros(len(GARMENT_LABELS))
    per_view = []
    for f in folders:
        img, m, y = load_view(f)
        if not m.any():
            continue
        pred = parser.parse(img, m)
        per_view.append(miou(pred, np.where(m, y, 0), len(GARMENT_LABELS))[0])
        for c in range(1, len(GARMENT_LABELS)):
            a, b = pred == c, (y == c) & m
            inter[c] += (a & b).sum()
            union[c] += (a | b).sum()
    iou = {GARMENT_LABELS[c]: float(inter[c] / union[c]) for c in range(1, len(GARMENT_LABELS)) if union[c] > 0}
    return {"miou": float(np.mean(list(iou.values()))) if iou else float("nan"), "per_class": iou,
            "mean_view_miou": float(np.nanmean(per_view)) if per_view else float("nan"), "views": len(per_view)}


def train(args) -> dict:
    from diffav.nn.parser import GarmentParser, ParserConfig, ParserNet

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    t0 = time.time()
    folders = view_folders(args.data, args.limit)
    data = precrop(folders)
    n = len(data["rgb"])
    print(f"parser: {n} training views cropped in {time.time() - t0:.1f} s", flush=True)
    cfg = ParserConfig(width=args.width, levels=args.levels, crop=args.crop)
    net = ParserNet(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    deadline = t0 + args.minutes * 60
    step, losses = 0, []
    t_train = time.time()
    while step < args.steps and time.time() < deadline:
        lr = args.lr * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * min(1.0, (time.time() - t_train) / max(deadline - t_train, 1e-6)))))
        for g in opt.param_groups:
            g["lr"] = lr
        x, y = batch(data, rng.integers(0, n, args.batch), cfg.crop, rng)
        loss = torch.nn.functional.cross_entropy(net(x), y, ignore_index=-1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        step += 1
        if step % args.log_every == 0:
            print(f"parser: step {step}, loss {np.mean(losses[-args.log_every:]):.4f}, lr {lr:.2e}, {time.time() - t0:.0f} s", flush=True)
    net.eval()
    parser = GarmentParser(net)
    summary = {"steps": step, "train_minutes": round((time.time() - t_train) / 60, 2), "train_views": n, "batch": args.batch,
               "final_loss": float(np.mean(losses[-50:])) if losses else None, "data": str(args.data), "seed": args.seed}
    if args.test:
        test = view_folders(args.test, args.test_limit)
        summary["held_out"] = evaluate(parser, test)
        summary["held_out"]["data"] = str(args.test)
    parser.save(args.out, summary)
    print(json.dumps(summary, indent=1), flush=True)
    return summary


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="train_parser.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="dataset root (diffav dataset build --out) for training views")
    p.add_argument("--test", default=None, help="dataset root of held-out subjects for the mIoU")
    p.add_argument("--out", default="diffav/assets/models/parser.safetensors", help="weights file (.safetensors)")
    p.add_argument("--minutes", type=float, default=25.0, help="wall-clock budget of the training loop")
    p.add_argument("--steps", type=int, default=100000, help="at most this many steps")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--crop", type=int, default=128, help="network input side, pixels")
    p.add_argument("--width", type=int, default=16, help="channels of the first U-Net level")
    p.add_argument("--levels", type=int, default=3)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, default=None, help="use at most this many training views")
    p.add_argument("--test-limit", type=int, default=None)
    p.add_argument("--log-every", type=int, default=50)
    return p.parse_args(argv)


def main(argv=None) -> int:
    train(parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
