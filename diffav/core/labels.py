"""Garment labels: one name per integer label of the segmentation passes, the parser, the
completion networks and every label map on disk."""

from __future__ import annotations

GARMENT_LABELS: tuple[str, ...] = ("background", "skin", "face", "hair", "upper", "lower", "shoes")
