"""What the encoder stages write beside the weights: curves and a confusion matrix."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from stages.atomic import atomic_path, write_json
from stages.encoders.files import save_encoder
from stages.plots import matrix_png

CURVE_COLUMNS = ("epoch", "train_loss", "train_acc", "val_loss", "val_acc")


def write_curves(path: Path, history: list[dict]) -> None:
    """Per-epoch curves as TSV (a DVC plot: x = epoch)."""
    lines = ["\t".join(CURVE_COLUMNS)]
    for row in history:
        lines.append("\t".join(str(row["epoch"]) if c == "epoch" else f"{row[c]:.6f}" for c in CURVE_COLUMNS))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def confusion(y_true: np.ndarray, y_pred: np.ndarray, k: int) -> np.ndarray:
    """int64[k, k]: rows = true bucket, columns = predicted bucket."""
    return np.bincount(y_true.astype(np.int64) * k + y_pred, minlength=k * k).reshape(k, k)


def confusion_png(path: Path, matrix: np.ndarray, labels: list[str], title: str) -> None:
    """The confusion matrix as a picture: cells shaded by row share, with the share and count printed."""
    matrix_png(path, matrix, labels, title, "predicted bucket", "true bucket")


def write_stage_outputs(
    out_path: Path, model, cfg, info: dict, report_dir: Path, history: list[dict], metrics: dict,
    resume: Path, picture: Callable[[Path], None],
) -> None:  # fmt: skip
    """An encoder stage's end: the encoder file, its curves, its picture (`picture(report_dir)`), its
    metrics, and the resume file gone (the run is complete: nothing to resume)."""
    save_encoder(out_path, model, cfg, info)
    report_dir.mkdir(parents=True, exist_ok=True)
    write_curves(report_dir / "curves.tsv", history)
    picture(report_dir)
    write_json(report_dir / "metrics.json", metrics)
    resume.unlink(missing_ok=True)
