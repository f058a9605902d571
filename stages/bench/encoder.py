"""Benchmark of encoder training (`python -m stages.bench encoder`).

Training pairs/s of the TDC at the paper's size (batch 128, 64 channels, 256-d)
on 8×8 and 16×16 videos, through the stage's own loop, in two runtimes built
in the same process from the same initial weights:

    plain      fp32, NCHW, `nn.Embedding` lookups, foreach Adam, torch's default
               threads (one per core): an eager PyTorch loop
    optimized  the stage's runtime: bf16 autocast where the CPU has bf16 units,
               channels-last, the embedding folded into the first conv, tiny-grid
               convs as matmuls, max-pool before ReLU, fused Adam, its thread
               choice (`cpu_threads`)

Repeats alternate between the two (the machine is shared and noisy); medians
are printed. With `--accuracy-steps N` both are then trained N more steps on
the same batches and their validation accuracy is compared (no loss of accuracy).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import torch

from stages.demos import run_demos
from stages.encoders.data import load_encoder_data
from stages.encoders.kinds import build_network
from stages.encoders.networks import NetConfig
from stages.encoders.train import epoch_order, resolve_runtime, train_epoch
from stages.pairs import run_pairs
from stages.params import DatasetParams, DemosParams, PairsParams, SplitSizes, TdcParams
from stages.tdc import PairObjective

WORLDS = {
    8: DatasetParams(grid_size=8, mazes=300, min_rooms=1, max_rooms=2, seed=900),
    16: DatasetParams(grid_size=16, mazes=60, min_rooms=3, max_rooms=6, seed=901),
}


def _video(root: Path, ds: DatasetParams, val_pairs: int):
    run_demos(ds, DemosParams(image_mazes=0), root / "demos", root / "demos.json", workers=2)
    pairs = PairsParams(sizes=SplitSizes(train=50_000, val=val_pairs, test=1000), shard_rows=50_000)
    run_pairs(ds, pairs, root / "demos" / "frames.parquet", root / "pairs", root / "pairs.json")
    return load_encoder_data(root / "demos" / "frames.parquet", root / "pairs", ds.grid_size)


def bench_encoder(repeats: int, steps: int, accuracy_steps: int, threads: int, sizes=(8, 16)) -> None:
    params = TdcParams(threads=threads)
    for w in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            data = _video(Path(tmp), WORLDS[w], val_pairs=5000)
        cfg = NetConfig("tdc", w, channels=params.channels, embedding_dim=params.embedding_dim)
        runs = {}
        for mode in ("plain", "optimized"):
            runtime = resolve_runtime(params, w, plain=mode == "plain")
            torch.manual_seed(0)  # the same initial weights in both
            model = runtime.prepare(build_network(cfg, fast=runtime.fast_embedding))
            kw = {"fused": True} if runtime.fused_adam else {"foreach": True}
            runs[mode] = (runtime, model, torch.optim.Adam(model.parameters(), lr=params.lr, **kw))
        objective = PairObjective(data, runs["optimized"][0], params.eval_batch_size)
        gen = torch.Generator().manual_seed(0)
        n = steps * params.batch_size

        def train(mode, epoch, size, runs=runs, objective=objective, gen=gen):
            runtime, model, opt = runs[mode]
            order = torch.from_numpy(epoch_order(0, epoch, objective.train_size, size))
            return train_epoch(model, objective, opt, runtime, order, params, gen, epoch, False)

        for mode in runs:  # warm-up: oneDNN picks and caches its kernels
            train(mode, 0, 3 * params.batch_size)
        rates = {m: [] for m in runs}
        for r in range(repeats):
            for mode in runs:
                t = time.perf_counter()
                train(mode, 1 + r, n)
                rates[mode].append(n / (time.perf_counter() - t))
        med = {m: statistics.median(v) for m, v in rates.items()}
        desc = runs["optimized"][0].describe()
        print(
            f"encoder {w}x{w}: plain fp32 {med['plain']:7.0f} pairs/s | optimized ({desc['precision']}, "
            f"channels-last, {desc['threads']} threads) {med['optimized']:7.0f} pairs/s | "
            f"x{med['optimized'] / med['plain']:.2f}  (median of {repeats} x {n} pairs; "
            f"plain {[round(x) for x in rates['plain']]}, optimized {[round(x) for x in rates['optimized']]})"
        )
        if accuracy_steps:
            acc = {}
            for mode, (runtime, model, _) in runs.items():
                t = time.perf_counter()
                train(mode, 1000, accuracy_steps * params.batch_size)
                model.eval()
                with torch.inference_mode(), runtime.autocast():
                    acc[mode] = objective.evaluate(model, "val")["acc"]
                acc[mode + "_s"] = time.perf_counter() - t
            print(
                f"encoder {w}x{w}: val accuracy after {accuracy_steps} more steps on the same batches: "
                f"plain {acc['plain']:.4f} ({acc['plain_s']:.0f} s), optimized {acc['optimized']:.4f} "
                f"({acc['optimized_s']:.0f} s)"
            )
