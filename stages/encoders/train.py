"""The training loop both encoders share: runtime choice, epochs, resume files, early stopping.

Data lives in memory as tensors on the training device (frames once as
uint8[F, W, W, 3], samples as index arrays); a batch is gathered by indexing, so
there is no data loader and no copy per sample. The batch order of epoch e is a
function of (seed, e) alone, and every epoch ends with a resume file holding the
model, the optimiser and the early-stopping state: an interrupted run resumed
from it gives the same weights as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from stages.atomic import atomic_path
from stages.params import EncoderParams
from stages.runtime import cpu_has_bf16, fingerprint, resolve_device

# ---------------------------------------------------------------- runtime


@dataclass(frozen=True)
class Runtime:
    """Where and how the networks run. `plain()` is the benchmark's baseline."""

    device: torch.device
    bf16: bool  # autocast matmuls and convolutions to bfloat16 (weights stay fp32)
    channels_last: bool  # NHWC memory: what oneDNN and tensor cores want
    fast_embedding: bool  # networks.CellEmbedding(fast=...)
    fused_adam: bool

    def autocast(self):
        if not self.bf16:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=torch.bfloat16)

    def prepare(self, model: torch.nn.Module) -> torch.nn.Module:
        model = model.to(self.device)
        return model.to(memory_format=torch.channels_last) if self.channels_last else model

    def describe(self) -> dict:
        return {
            "device": str(self.device),
            "precision": "bf16 autocast" if self.bf16 else "fp32",
            "channels_last": self.channels_last,
            "threads": torch.get_num_threads() if self.device.type == "cpu" else None,
        }


#: Grids below this side train on one CPU thread when `threads` is 0 (auto).
SMALL_GRID = 16


def cpu_threads(requested: int, grid_size: int) -> int:
    """Torch CPU threads: `requested`, or for 0 (auto) one per core, but one for small grids.

    An 8×8 frame's convolutions are too small to split across cores: the
    threads mostly wait for each other, and one thread trains faster than two
    (README, Speed). More threads than cores oversubscribe the machine.
    """
    if requested:
        return requested
    return 1 if grid_size < SMALL_GRID else os.cpu_count() or 1


def resolve_runtime(params: EncoderParams, grid_size: int, plain: bool = False) -> Runtime:
    """The runtime `params` ask for on `grid_size` frames; `plain=True`: fp32, eager defaults
    (the baseline; threads as torch's default, one per core, unless `params.threads` says)."""
    device = resolve_device(params.device)
    if device.type == "cpu":
        threads = (params.threads or os.cpu_count() or 1) if plain else cpu_threads(params.threads, grid_size)
        torch.set_num_threads(threads)
    else:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True
    if plain:
        return Runtime(device, bf16=False, channels_last=False, fast_embedding=False, fused_adam=False)
    if params.precision == "auto":
        bf16 = torch.cuda.is_bf16_supported() if device.type == "cuda" else cpu_has_bf16()
    else:
        bf16 = params.precision == "bf16"
    return Runtime(device, bf16=bf16, channels_last=True, fast_embedding=True, fused_adam=True)


# ---------------------------------------------------------------- tasks


class Objective(Protocol):
    """What `fit` trains: a self-supervised objective over in-memory samples."""

    name: str  # "tdc" or "vae"
    unit: str  # what one sample is, for the progress bar ("pair", "frame")
    train_size: int

    def begin_epoch(self, epoch: int) -> None:
        """Called before training epoch `epoch` (1-based): for schedules that depend on it."""
        ...

    def train_loss(
        self, model: torch.nn.Module, idx: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean loss, summed accuracy) on training samples `idx`: accuracy per sample, summed."""
        ...

    def evaluate(self, model: torch.nn.Module, split: str) -> dict:
        """At least {"loss", "acc"} over a whole split, in eval mode."""
        ...

    def score(self, metrics: dict) -> float:
        """The early-stopping score of an evaluation (higher is better)."""
        ...


def epoch_order(seed: int, epoch: int, n: int, size: int) -> np.ndarray:
    """Training-sample indices of one epoch: `size` of them (0: n), chained permutations."""
    size = size or n
    rng = np.random.default_rng([seed, epoch])
    parts, have = [], 0
    while have < size:
        parts.append(rng.permutation(n))
        have += n
    return np.concatenate(parts)[:size]


# ---------------------------------------------------------------- loop


@dataclass
class FitState:
    """Everything a resume file holds besides the weights and the optimiser."""

    epoch: int = 0  # epochs completed
    history: list[dict] = field(default_factory=list)
    best_score: float = -float("inf")
    best_epoch: int = 0
    bad_epochs: int = 0
    seconds: float = 0.0  # training wall time so far (for the report; not part of the result)
    samples: int = 0
    resumed_from: int = 0


#: Params a resumed run may change: the budget and how evaluation runs, not what the weights become.
RESUMABLE_PARAMS = ("eval_batch_size", "threads", "epochs", "patience")


def run_fingerprint(params: EncoderParams, runtime: Runtime, *parts) -> str:
    """What a resume file must match to be resumed from: the training params (but RESUMABLE_PARAMS; the
    epochs count where the learning rate's schedule spans them), `parts` (network config, data
    digest, ...) and the precision."""
    resumable = [k for k in RESUMABLE_PARAMS if not (k == "epochs" and params.schedule != "constant")]
    return fingerprint(params.model_dump(exclude=set(resumable)), *parts, runtime.describe()["precision"])


def resume_path(out_path: Path) -> Path:
    """Where the stage writing `out_path` keeps its per-epoch resume file: `.<stem>.resume` beside it."""
    return out_path.with_name(f".{out_path.stem}.resume")


def save_resume(path: Path, fingerprint: str, model, optimizer, best_state, state: FitState) -> None:
    with atomic_path(path) as tmp:
        torch.save(
            {
                "fingerprint": fingerprint,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "best_state": best_state,
                "state": state.__dict__,
            },
            tmp,
        )


def load_resume(path: Path, fingerprint: str) -> dict | None:
    """The resume file at `path` if it belongs to this very run (same params and data), else None."""
    if not path.exists():
        return None
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a resume file is a cache: a broken one is discarded, not fatal
        print(f"{path}: unreadable resume file ignored ({type(e).__name__}: {e})")
        return None
    if not isinstance(saved, dict) or saved.get("fingerprint") != fingerprint:
        print(f"{path}: resume file of other params or data ignored; starting afresh")
        return None
    return saved


def fit(
    model: torch.nn.Module,
    objective: Objective,
    params: EncoderParams,
    runtime: Runtime,
    resume: Path | None = None,
    fingerprint: str = "",
    progress: bool = False,
    on_epoch_end: Callable[[int, dict], None] | None = None,
) -> FitState:
    """Train `model` on `objective`; leave it holding the weights of its best validation epoch.

    Resumes from `resume` when it holds an earlier run with the same
    `fingerprint`, and writes one there after every epoch. Early stopping:
    after `params.patience` epochs without a better validation score.
    """
    opt_kwargs = {"fused": True} if runtime.fused_adam else {}
    optimizer = torch.optim.Adam(model.parameters(), lr=params.lr, **opt_kwargs)
    state, best_state = FitState(), None
    saved = load_resume(resume, fingerprint) if resume else None
    if saved is not None:
        model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        best_state, state = saved["best_state"], FitState(**saved["state"])
        state.resumed_from = state.epoch
        if progress:
            print(f"{resume}: resuming after epoch {state.epoch}")
    while state.epoch < params.epochs and state.bad_epochs < params.patience:
        epoch = state.epoch + 1
        t0 = time.perf_counter()
        order = torch.from_numpy(epoch_order(params.seed, epoch, objective.train_size, params.epoch_size))
        order = order.to(runtime.device)
        generator = torch.Generator(runtime.device).manual_seed(params.seed * 100_003 + epoch)
        objective.begin_epoch(epoch)
        train = train_epoch(model, objective, optimizer, runtime, order, params, generator, epoch, progress)
        model.eval()
        with torch.inference_mode(), runtime.autocast():
            val = objective.evaluate(model, "val")
        state.seconds += time.perf_counter() - t0
        state.samples += len(order)
        row = {
            "epoch": epoch,
            "train_loss": train["loss"],
            "train_acc": train["acc"],
            "val_loss": val["loss"],
            "val_acc": val["acc"],
        }
        state.history.append(row)
        score = objective.score(val)
        if score > state.best_score:
            state.best_score, state.best_epoch, state.bad_epochs = score, epoch, 0
            best_state = copy.deepcopy({k: v.detach().cpu() for k, v in model.state_dict().items()})
        else:
            state.bad_epochs += 1
        state.epoch = epoch
        if progress:
            left = (params.epochs - epoch) * state.seconds / epoch  # the mean epoch so far
            print(
                f"{objective.name} epoch {epoch}/{params.epochs}: train loss {row['train_loss']:.4f} "
                f"acc {row['train_acc']:.4f} | val loss {row['val_loss']:.4f} acc {row['val_acc']:.4f} "
                f"| {time.perf_counter() - t0:.0f} s, about {left / 60:.0f} min left at this rate"
                + (f" ({runtime.describe()['precision']})" if epoch == state.resumed_from + 1 else "")
            )
        if resume:
            save_resume(resume, fingerprint, model, optimizer, best_state, state)
        if on_epoch_end is not None:
            on_epoch_end(epoch, row)
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return state


def learning_rate(params: EncoderParams, step: int, total: int) -> float:
    """The rate of optimiser step `step` of `total`: constant, or one cycle (linear warm-up from
    lr/25 to lr over the first `warmup` share, then cosine decay to lr/1e4)."""
    if params.schedule == "constant":
        return params.lr
    ramp = params.warmup * total
    if step < ramp:
        return params.lr * (1 / 25 + (1 - 1 / 25) * step / ramp)
    done = (step - ramp) / max(total - ramp, 1)
    low = params.lr / 1e4
    return low + (params.lr - low) * 0.5 * (1 + math.cos(math.pi * min(done, 1.0)))


def batch_starts(n: int, batch_size: int) -> list[int]:
    """First sample of each batch of an epoch of n; a last batch of one sample (it cannot be
    batch-normalised) is folded into the one before."""
    starts = list(range(0, n, batch_size))
    if len(starts) > 1 and n - starts[-1] < 2:
        starts.pop()
    return starts


def train_epoch(
    model, objective: Objective, optimizer, runtime: Runtime, order, params: EncoderParams, generator, epoch, progress
):
    model.train()
    batch_size = params.batch_size
    loss_sum = torch.zeros((), device=runtime.device)
    correct = torch.zeros((), device=runtime.device)
    seen, n = 0, len(order)
    starts = batch_starts(n, batch_size)
    first, total = (epoch - 1) * len(starts), params.epochs * len(starts)  # every epoch has as many steps
    desc = f"{objective.name} epoch {epoch}"
    bar = tqdm(total=n, desc=desc, unit=objective.unit, unit_scale=True, disable=not progress)
    for k, s in enumerate(starts):
        idx = order[s : starts[k + 1] if k + 1 < len(starts) else n]
        if params.schedule != "constant":
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(params, first + k, total)
        with runtime.autocast():
            loss, hits = objective.train_loss(model, idx, generator)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        loss_sum += loss.detach() * len(idx)
        correct += hits
        seen += len(idx)
        bar.update(len(idx))
        if progress and k % 50 == 0:  # a host sync; rarely
            bar.set_postfix(loss=f"{loss_sum.item() / seen:.4f}", acc=f"{correct.item() / seen:.4f}")
    bar.close()
    return {"loss": loss_sum.item() / seen, "acc": correct.item() / seen}
