"""The completion dataset: partial UV maps of scans seen from random frontal views, with their
ground truth. Build it with ``diffav dataset build`` (:func:`build_dataset`); read it with
:class:`diffav.completion.dataset.CompletionDataset`."""

from diffav.data.dataset.config import BuildConfig, RunOptions, parse_shard
from diffav.data.dataset.run import build_dataset, format_summary

__all__ = ["BuildConfig", "RunOptions", "build_dataset", "format_summary", "parse_shard"]
