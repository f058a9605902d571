"""Stage `tdc`: the temporal-distance classifier of one dataset (the paper's task 1, §4.2).

Trains φ (stages/encoders/networks.py: per-channel embeddings, three conv–BN–ReLU
blocks, three residual blocks, 256-d) jointly with the classifier φ(a) ⊙ φ(b) →
MLP → bucket, by cross-entropy on the train pairs (by default each under one
of the grid's 8 rotations and mirror images: stages/encoders/augment.py), Adam,
early stopping on validation accuracy; scores the test pairs overall, per
bucket, within and across mazes, beside the pairs stage's oracle and the
paper's Table 1.

    python -m stages.tdc maze16_10k              # what `dvc repro` runs

Writes `data/encoders/<dataset>/tdc.safetensors` (stages/encoders/files.py) and
`reports/encoders/<dataset>/tdc/{metrics.json, curves.tsv, confusion.png}`.
An interrupted run resumes from `data/encoders/<dataset>/.tdc.resume`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from stages import paper
from stages.encoders.augment import Dihedral
from stages.encoders.data import EncoderData, load_encoder_data
from stages.encoders.kinds import build_network
from stages.encoders.networks import PAPER_CODE_DIFFERENCES, NetConfig
from stages.encoders.report import confusion, confusion_png, write_stage_outputs
from stages.encoders.train import Runtime, fit, resolve_runtime, resume_path, run_fingerprint
from stages.errors import run_cli
from stages.params import DatasetParams, TdcParams, load_params, stage_parser
from stages.paths import DatasetPaths
from stages.records import PairSplit


class PairObjective:
    """Classify the time-difference bucket of frame pairs; samples are rows of the pair splits."""

    name, unit = "tdc", "pair"

    def __init__(self, data: EncoderData, runtime: Runtime, eval_batch_size: int, augment: str = "none"):
        dev = runtime.device
        self.obs = torch.from_numpy(np.ascontiguousarray(data.frames.obs)).to(dev)  # uint8[F, W, W, 3], once
        self.splits = {
            s: tuple(torch.tensor(np.asarray(x, dtype=np.int64), device=dev) for x in (p.a, p.b, p.bucket))
            for s, p in data.pairs.items()
        }
        self.train_size = len(data.pairs["train"])
        self.eval_batch_size = eval_batch_size
        self.augment = Dihedral(data.frames.grid_size, dev) if augment == "dihedral" else None

    def begin_epoch(self, epoch):
        pass  # no schedule

    def train_loss(self, model, idx, generator):
        a, b, y = (x[idx] for x in self.splits["train"])
        obs_a, obs_b = self.obs[a], self.obs[b]
        if self.augment is not None:  # one transform per pair, the same for both frames
            k = self.augment.draw(len(idx), generator)
            obs_a, obs_b = self.augment(obs_a, k), self.augment(obs_b, k)
        logits = model(obs_a, obs_b).float()
        return F.cross_entropy(logits, y), (logits.argmax(1) == y).sum()

    def predict(self, model, split: str) -> tuple[np.ndarray, float]:
        """Predicted buckets of a whole split and the mean cross-entropy (call in eval/inference mode)."""
        a, b, y = self.splits[split]
        preds, loss = [], 0.0
        for s in range(0, len(a), self.eval_batch_size):
            sl = slice(s, s + self.eval_batch_size)
            logits = model(self.obs[a[sl]], self.obs[b[sl]]).float()
            loss += F.cross_entropy(logits, y[sl], reduction="sum").item()
            preds.append(logits.argmax(1).cpu())
        return torch.cat(preds).numpy(), loss / len(a)

    def evaluate(self, model, split: str) -> dict:
        pred, loss = self.predict(model, split)
        return {"loss": loss, "acc": float((pred == self.splits[split][2].cpu().numpy()).mean())}

    def score(self, metrics: dict) -> float:
        return metrics["acc"]


def differences_from_paper_recipe(params: TdcParams) -> list[str]:
    """How the TDC's training departs from the paper's §4.2 (Adam at a constant 1e-4, batch 128, 15
    epochs of the 500k training pairs, no augmentation); empty for the paper's exact recipe."""
    out = []
    if params.schedule == "onecycle":
        out.append(f"one-cycle learning rate: {params.warmup:.0%} linear warm-up to {params.lr:g}, cosine decay "
                   "(the paper: constant 0.0001)")  # fmt: skip
    elif params.lr != 1e-4:
        out.append(f"learning rate {params.lr:g} (the paper: 0.0001)")
    if params.batch_size != 128:
        out.append(f"batch {params.batch_size} (the paper: 128)")
    if params.epochs != 15 or params.epoch_size:
        size = f"{params.epoch_size:,} samples" if params.epoch_size else "the whole train split"
        out.append(f"{params.epochs} epochs of {size} (the paper: 15 of the whole train split)")
    if params.augment == "dihedral":
        out.append("dihedral augmentation: each train pair under one of the grid's 8 rotations and mirror images "
                   "(the paper: none)")  # fmt: skip
    return out


def test_metrics(pred: np.ndarray, pairs: PairSplit, labels: list[str]) -> dict:
    hit = pred == pairs.bucket
    acc = lambda sel: round(float(hit[sel].mean()), 4) if sel.any() else None  # noqa: E731
    return {
        "pairs": len(hit),
        "accuracy": acc(np.ones_like(hit)),
        "per_bucket": {lab: acc(pairs.bucket == k) for k, lab in enumerate(labels)},
        "within_maze": acc(pairs.same_maze),
        "cross_maze": acc(~pairs.same_maze),
        "cross_maze_pairs": int((~pairs.same_maze).sum()),
    }


def read_oracle(pairs_report: Path | None) -> dict | None:
    """The pairs stage's oracle accuracy per split (the reference beside the TDC's)."""
    if pairs_report is None or not Path(pairs_report).exists():
        return None
    report = json.loads(Path(pairs_report).read_text())
    return {s: report[s]["oracle_accuracy"] for s in ("train", "val", "test") if s in report}


def run_tdc(
    dataset: DatasetParams,
    buckets: list[list[int]],
    params: TdcParams,
    frames_path: Path,
    pairs_dir: Path,
    out_path: Path,
    report_dir: Path,
    pairs_report: Path | None = None,
    progress: bool = False,
    on_epoch_end: Callable[[int, dict], None] | None = None,
) -> dict:
    """The whole stage for one dataset; returns the metrics written to `report_dir/metrics.json`."""
    out_path, report_dir = Path(out_path), Path(report_dir)
    ranges = [(b[0], b[-1]) for b in buckets]  # as pairs.bucket_ranges
    data = load_encoder_data(frames_path, pairs_dir, dataset.grid_size, ranges).limit_val(params.val_size)
    labels = ["-".join(map(str, b)) for b in buckets]
    runtime = resolve_runtime(params, dataset.grid_size)
    cfg = NetConfig(
        kind="tdc",
        grid_size=dataset.grid_size,
        channels=params.channels,
        embedding_dim=params.embedding_dim,
        downsample=params.downsample,
        classes=len(buckets),
    )
    torch.manual_seed(params.seed)
    model = runtime.prepare(build_network(cfg, fast=runtime.fast_embedding))
    objective = PairObjective(data, runtime, params.eval_batch_size, params.augment)
    key = run_fingerprint(params, runtime, cfg.to_dict(), buckets, data.digest())
    resume = resume_path(out_path)
    state = fit(model, objective, params, runtime, resume, key, progress, on_epoch_end)

    with torch.inference_mode(), runtime.autocast():
        pred, test_loss = objective.predict(model, "test")
    matrix = confusion(data.pairs["test"].bucket, pred, len(labels))
    test = {
        "loss": round(test_loss, 4),
        **test_metrics(pred, data.pairs["test"], labels),
        "confusion": matrix.tolist(),  # rows: the true bucket; columns: the predicted one
    }
    oracle = read_oracle(pairs_report)
    metrics = {
        "dataset": {"grid_size": dataset.grid_size, "mazes": dataset.mazes},
        "test": test,
        "oracle_test": oracle["test"] if oracle else None,
        "paper_table1": paper.TABLE1.get((dataset.grid_size, dataset.mazes)),
        "best_val_accuracy": round(state.best_score, 4),
        "best_epoch": state.best_epoch,
        "epochs_run": state.epoch,
        "stopped_early": state.epoch < params.epochs,
        "train_pairs_seen": state.samples,
        "network": cfg.to_dict(),
        "differences_from_public_code": PAPER_CODE_DIFFERENCES,
        "differences_from_paper_recipe": differences_from_paper_recipe(params),
        # Wall time varies run to run (the rest of this file does not).
        "timing": {
            "train_seconds": round(state.seconds, 1),
            "pairs_per_second": round(state.samples / max(state.seconds, 1e-9), 1),
            **runtime.describe(),
        },
    }
    info = {
        "dataset": dataset.model_dump(),
        "params": params.model_dump(),
        "buckets": buckets,
        "best_epoch": state.best_epoch,
    }
    title = f"TDC test confusion, {dataset.grid_size}x{dataset.grid_size} x{dataset.mazes}: acc {test['accuracy']:.1%}"
    write_stage_outputs(out_path, model, cfg, info, report_dir, state.history, metrics, resume,
                        lambda folder: confusion_png(folder / "confusion.png", matrix, labels, title))  # fmt: skip
    return metrics


def main(argv: list[str] | None = None) -> None:
    parser = stage_parser(__doc__)
    args = parser.parse_args(argv)
    params = load_params(args.params)
    name, paths = args.dataset, DatasetPaths(args.dataset)
    metrics = run_tdc(
        params.dataset(name),
        params.pairs.buckets,
        params.tdc_for(name),
        paths.frames,
        paths.pairs,
        paths.encoder("tdc"),
        paths.encoder_reports("tdc"),
        pairs_report=paths.pairs_report,
        progress=True,
    )
    t, o = metrics["test"], metrics["oracle_test"] or {}
    print(
        f"{name} tdc: test accuracy {t['accuracy']} (within maze {t['within_maze']}, cross {t['cross_maze']}); "
        f"oracle {o.get('all')}; paper {metrics['paper_table1']}"
    )


if __name__ == "__main__":
    run_cli(main)
