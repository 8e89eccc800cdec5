"""Reading a built dataset for training: one item per manifest line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from diffav.errors import InputError
from diffav.io.images import read_exr, read_image, read_label_map
from diffav.io.manifest import read_lines


class CompletionDataset(torch.utils.data.Dataset):
    """The samples of a ``manifest.jsonl``; file paths in it are relative to its folder.

    Each item is a dict of tensors (R = uv_res):

    - ``partial_texture`` (3, R, R) float32 in [0, 1] (sRGB, as stored), ``visibility``
      (1, R, R) float32 0/1, ``partial_segmentation`` (R, R) int64 labels;
    - when the subject has them: ``gt_texture`` (3, R, R) float32, ``gt_segmentation`` (R, R)
      int64, ``gt_displacement`` (3, R, R) float32 metres (tangent, bitangent, normal).

    The per-sample metadata (subject, view, camera, ...) is in :attr:`samples`. ``keys``, when
    given, limits the items read to those names.

    Raises:
        InputError: a missing manifest, or a corrupt line (naming the file and line number);
            a missing or unreadable sample file when an item is read (naming that file).
    """

    def __init__(self, manifest: str | Path, root: str | Path | None = None, keys=None):
        self.manifest = Path(manifest)
        self.root = Path(root) if root is not None else self.manifest.parent
        self.samples = read_lines(self.manifest)
        # Only these items are read from disk (None: all); a stage that trains on two of the six
        # maps need not decode the other four for every sample.
        self.keys = set(keys) if keys is not None else None

    def __len__(self) -> int:
        return len(self.samples)

    def _path(self, rel: str) -> Path:
        return self.root / rel

    def _wants(self, key: str) -> bool:
        return self.keys is None or key in self.keys

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        s = self.samples[index]
        f = s["files"]
        item = {}
        if self._wants("visibility"):
            item["visibility"] = _chw(read_image(self._path(f["visibility"]))[..., :1] > 0.5)
        if self._wants("partial_texture"):
            item["partial_texture"] = _chw(read_image(self._path(f["partial_texture"]))[..., :3])
        if self._wants("partial_segmentation"):
            item["partial_segmentation"] = torch.from_numpy(read_label_map(self._path(f["partial_segmentation"])).astype(np.int64))
        gt = s.get("gt") or {}
        if "texture" in gt and self._wants("gt_texture"):
            item["gt_texture"] = _chw(read_image(self._path(gt["texture"]))[..., :3])
        if "segmentation" in gt and self._wants("gt_segmentation"):
            item["gt_segmentation"] = torch.from_numpy(read_label_map(self._path(gt["segmentation"])).astype(np.int64))
        if "displacement" in gt and self._wants("gt_displacement"):
            path = self._path(gt["displacement"])
            ch = read_exr(path)
            try:
                disp = np.stack([ch["disp.T"], ch["disp.B"], ch["disp.N"]])
            except KeyError as exc:
                raise InputError(f"{path}: lacks displacement channel {exc}") from None
            item["gt_displacement"] = torch.from_numpy(disp.astype(np.float32))
        return item


def _chw(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img, np.float32)).permute(2, 0, 1).contiguous()
