"""What the encoder stages write beside the weights: curves and a confusion matrix."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from stages.atomic import atomic_path, write_json
from stages.encoders.files import save_encoder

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
    """The confusion matrix as a picture: cells shaded by row share, with the share printed."""
    from PIL import Image, ImageDraw, ImageFont

    k = len(labels)
    cell, left, top = 72, 56, 56  # pixels: a cell, the row-label margin, the title and column labels
    img = Image.new("RGB", (left + k * cell + 8, top + k * cell + 8), "white")
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    share = matrix / np.maximum(matrix.sum(1, keepdims=True), 1)
    draw.text((8, 6), title, fill="black", font=font)
    draw.text((left, 22), "predicted bucket ->", fill="black", font=font)
    draw.text((4, 22), "true", fill="black", font=font)
    for i in range(k):
        draw.text((left + i * cell + cell // 3, top - 16), labels[i], fill="black", font=font)
        draw.text((8, top + i * cell + cell // 3), labels[i], fill="black", font=font)
        for j in range(k):
            x0, y0 = left + j * cell, top + i * cell
            shade = int(255 * (1 - share[i, j]))
            draw.rectangle([x0, y0, x0 + cell - 2, y0 + cell - 2], fill=(shade, shade, 255))
            ink = "white" if share[i, j] > 0.5 else "black"
            draw.text((x0 + 10, y0 + cell // 3), f"{share[i, j]:.1%}", fill=ink, font=font)
            draw.text((x0 + 10, y0 + cell // 3 + 14), f"{matrix[i, j]}", fill=ink, font=font)
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")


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
