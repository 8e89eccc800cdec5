"""``diffav eval completion``: the completion networks against the baselines on a held-out dataset.

Wired into ``diffav.cli.main`` as a two-word command (``NESTED["eval"]["completion"]``);
``python -m diffav.cli.eval_cmd --data DIR --model RUN`` runs it standalone.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from diffav.cli.common import run_cli
from diffav.errors import InputError
from diffav.io.atomic import check_writable_dir, ensure_writable_dir, write_json

JSON_NAME = "eval_completion.json"
PNG_NAME = "eval_completion.png"


@dataclass
class EvalCompletionConfig:
    """Evaluate the three completion stages and the baselines (Telea inpainting, 3D mirror, per-part mean; mean displacement) on a held-out dataset: L1/PSNR/SSIM of textures, mIoU of segmentations, displacement RMSE, on the seen and unseen texels, and inference time.

    Attributes:
        data: a held-out dataset built with 'diffav dataset build' (with ground truth).
        model: folder with texture.safetensors, segmentation.safetensors and displacement.safetensors.
        train_data: a training dataset to fit the mean-displacement baseline on (skipped without it).
        out: output folder (eval_completion.json, eval_completion.png).
        max_samples: evaluate at most this many samples, spread over the dataset; all when omitted.
        sheet_samples: samples shown in eval_completion.png.
        progress: show a progress bar.
    """

    data: str
    model: str
    train_data: str | None = None
    out: str = "eval_out"
    max_samples: int | None = None
    sheet_samples: int = 4
    progress: bool = True

    def validate(self) -> EvalCompletionConfig:
        """Raise InputError (one line, naming the option) for a bad value or an unwritable
        output folder; return self. The dataset, the models and --max-samples are checked where
        they are read."""
        if self.sheet_samples < 0:
            raise InputError(f"--sheet-samples must be >= 0, got {self.sheet_samples}")
        check_writable_dir(self.out)
        return self


def run_eval_completion(cfg: EvalCompletionConfig) -> dict:
    """Evaluate and write OUT/eval_completion.json and OUT/eval_completion.png (each atomically);
    returns the result. The output folder is checked before any work.

    Raises:
        InputError: a missing or bad dataset or model, an unwritable output folder, a bad option.
    """
    from diffav.completion.evaluate import evaluate_completion

    out = Path(cfg.validate().out)
    result = evaluate_completion(
        cfg.data, cfg.model, cfg.train_data, cfg.max_samples, cfg.progress,
        sheet_path=out / PNG_NAME if cfg.sheet_samples else None, sheet_samples=cfg.sheet_samples,
    )
    ensure_writable_dir(out)
    write_json(out / JSON_NAME, result)
    result["json"] = str(out / JSON_NAME)
    return result


def eval_completion_command(cfg: EvalCompletionConfig) -> int:
    from diffav.completion.evaluate import format_table

    result = run_eval_completion(cfg)
    print(format_table(result))
    print(f"wrote {result['json']}" + (f" and {result['contact_sheet']}" if result.get("contact_sheet") else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m diffav.cli.eval_cmd``); errors as ``diffav`` prints them."""
    return run_cli(
        EvalCompletionConfig, eval_completion_command, argv, "diffav eval completion",
        "nothing was written; rerun the same command",
    )


if __name__ == "__main__":
    sys.exit(main())
