"""Moved to :mod:`diffav.demo`: the demo is a job on top of the photo job, which itself uses
diffav.avatar, so it cannot live below it. Kept for the imports not yet updated (cli/main.py,
eval/bench_photo.py, eval/bench_novel_views.py); import-linter ignores this one upward import."""

from diffav.demo import (  # noqa: F401  re-export
    HIPS,
    NOVEL_BACKGROUND,
    STAGES,
    DemoSettings,
    format_summary,
    run_demo,
    turned_camera,
    turned_views,
)
