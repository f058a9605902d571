"""Stage `vae`: the baseline encoder of one dataset, a VAE over single frames (the paper's §3, §4.2).

The encoder is the TDC's trunk with a 2·32-d head (latent mean and
log-variance); the decoder reconstructs the categorical grid, scored by a
cross-entropy per cell and channel; the loss is the negative ELBO, its KL term
warmed up over the first `kl_warmup_epochs` epochs (see `kl_weight`). The latent
mean is the VAE embedding. Samples are the frames the pairs of each split touch
(with `pairs.split: maze`, test frames come from mazes never trained on).

    python -m stages.vae maze16_10k              # what `dvc repro` runs

Writes `data/encoders/<dataset>/vae.safetensors` (stages/encoders/files.py) and
`reports/encoders/<dataset>/vae/{metrics.json, curves.tsv, reconstructions.png}`.
An interrupted run resumes from `data/encoders/<dataset>/.vae.resume`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from stages.encoders.data import EncoderData, load_encoder_data
from stages.encoders.kinds import build_network
from stages.encoders.networks import CHANNEL_NAMES, PAPER_CODE_DIFFERENCES, NetConfig, vae_loss
from stages.encoders.report import write_stage_outputs
from stages.encoders.train import Runtime, fit, resolve_runtime, resume_path, run_fingerprint
from stages.errors import run_cli
from stages.params import DatasetParams, VaeParams, load_params, stage_parser
from stages.paths import DatasetPaths
from stages.plots import image_rows
from stages.world.maze import OBJ_AGENT

EVAL_SEED = 12345  # the posterior samples of evaluation: fixed, so scores are reproducible


def cell_hits(logits: list[torch.Tensor], obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per frame: fraction of cells with all 3 channels right; per channel: right cells (summed);
    and how many frames decode the agent (object, colour, direction) on its true cell (summed)."""
    right = torch.stack([lg.argmax(1) == obs[..., i].long() for i, lg in enumerate(logits)], -1)  # [N, W, W, 3]
    agent = obs[..., 0] == OBJ_AGENT  # one cell per frame
    agent_right = (right.all(-1) & agent).flatten(1).any(1).sum()
    return right.all(-1).float().mean((1, 2)), right.float().mean((1, 2)).sum(0), agent_right


def kl_weight(epoch: int, warmup_epochs: int) -> float:
    """Weight of the KL term in training epoch `epoch` (1-based): (e / (n + 1)) up to 1.

    KL warm-up: with the full weight from the first step the posterior collapses
    onto the maze's layout and the decoder never learns the one-cell agent
    (README, Encoders, has the measurement). Only training sees the weight:
    validation, early stopping and the test score the true ELBO, and the
    `train_loss` curve is the weighted loss.
    """
    return min(1.0, epoch / (warmup_epochs + 1))


class FrameObjective:
    """Reconstruct single frames; samples are the frames of each split."""

    name, unit = "vae", "frame"

    def __init__(
        self, data: EncoderData, runtime: Runtime, eval_batch_size: int, kl_warmup_epochs: int = 0,
        agent_weight: float = 1.0,
    ):  # fmt: skip
        dev = runtime.device
        self.obs = torch.from_numpy(np.ascontiguousarray(data.frames.obs)).to(dev)
        self.splits = {s: torch.from_numpy(data.split_frames(s)).to(dev) for s in data.pairs}
        self.train_size = len(self.splits["train"])
        self.eval_batch_size = eval_batch_size
        self.device = dev
        self.kl_warmup_epochs = kl_warmup_epochs
        self.kl_weight = 1.0
        self.agent_weight = agent_weight

    def begin_epoch(self, epoch):
        self.kl_weight = kl_weight(epoch, self.kl_warmup_epochs)

    def train_loss(self, model, idx, generator):
        x = self.obs[self.splits["train"][idx]]
        logits, mean, log_var = model(x, generator)
        weight = None
        if self.agent_weight != 1.0:  # the agent's cell counts agent_weight times in training
            weight = 1.0 + (self.agent_weight - 1.0) * (x[..., 0] == OBJ_AGENT).float()
        _, recon, kl = vae_loss(logits, x, mean, log_var, weight)
        return recon + self.kl_weight * kl, cell_hits(logits, x)[0].sum()

    def evaluate(self, model, split: str) -> dict:
        """Negative ELBO (one posterior sample, fixed seed), its parts, and accuracy of the mean's decoding."""
        frames = self.splits[split]
        generator = torch.Generator(self.device).manual_seed(EVAL_SEED)
        total = {"loss": 0.0, "recon": 0.0, "kl": 0.0, "acc": 0.0, "agent": 0.0}
        channel = torch.zeros(3)
        for s in range(0, len(frames), self.eval_batch_size):
            x = self.obs[frames[s : s + self.eval_batch_size]]
            logits, mean, log_var = model(x, generator)
            loss, recon, kl = vae_loss(logits, x, mean, log_var)
            cells, per_channel, agent = cell_hits(model.decode(mean), x)
            for k, v in (("loss", loss), ("recon", recon), ("kl", kl)):
                total[k] += v.item() * len(x)
            total["acc"] += cells.sum().item()
            total["agent"] += agent.item()
            channel += per_channel.float().cpu()
        n = len(frames)
        out = {k: v / n for k, v in total.items()}
        out["channel_acc"] = {c: float(channel[i] / n) for i, c in enumerate(CHANNEL_NAMES)}
        out["frames"] = n
        return out

    def score(self, metrics: dict) -> float:
        return -metrics["loss"]


def reconstruction_png(path: Path, model, objective: FrameObjective, title: str, n: int = 8, tile_px: int = 8) -> None:
    """Top row: n test frames; bottom row: the decoding of their latent means."""
    from stages.world.render import render_frames

    frames = objective.splits["test"]
    pick = frames[torch.linspace(0, len(frames) - 1, min(n, len(frames))).long()]
    x = objective.obs[pick]
    with torch.inference_mode():
        logits = model.decode(model.embed(x))
    recon = torch.stack([lg.argmax(1) for lg in logits], -1).to(torch.uint8)
    top, bottom = (list(render_frames(t.cpu().numpy(), tile_px)) for t in (x, recon))
    image_rows(path, title, [("test frame", top), ("decoded", bottom)], cells=x.shape[1])


def run_vae(
    dataset: DatasetParams,
    params: VaeParams,
    frames_path: Path,
    pairs_dir: Path,
    out_path: Path,
    report_dir: Path,
    progress: bool = False,
    on_epoch_end: Callable[[int, dict], None] | None = None,
) -> dict:
    """The whole stage for one dataset; returns the metrics written to `report_dir/metrics.json`."""
    out_path, report_dir = Path(out_path), Path(report_dir)
    data = load_encoder_data(frames_path, pairs_dir, dataset.grid_size).limit_val(params.val_size)
    runtime = resolve_runtime(params, dataset.grid_size)
    cfg = NetConfig(
        kind="vae",
        grid_size=dataset.grid_size,
        channels=params.channels,
        embedding_dim=params.latent_dim,
        downsample=params.downsample,
    )
    torch.manual_seed(params.seed)
    model = runtime.prepare(build_network(cfg, fast=runtime.fast_embedding))
    objective = FrameObjective(data, runtime, params.eval_batch_size, params.kl_warmup_epochs, params.agent_weight)
    key = run_fingerprint(params, runtime, cfg.to_dict(), data.digest())
    resume = resume_path(out_path)
    state = fit(model, objective, params, runtime, resume, key, progress, on_epoch_end)

    with torch.inference_mode(), runtime.autocast():
        test = objective.evaluate(model, "test")
    cells = dataset.grid_size**2 * 3
    metrics = {
        "dataset": {"grid_size": dataset.grid_size, "mazes": dataset.mazes},
        "test": {
            "frames": test["frames"],
            "neg_elbo": round(test["loss"], 4),
            "reconstruction_loss": round(test["recon"], 4),  # nats per frame
            "reconstruction_loss_per_cell_channel": round(test["recon"] / cells, 6),
            "kl": round(test["kl"], 4),
            "cell_accuracy": round(test["acc"], 4),  # cells with all three channels right
            "channel_accuracy": {k: round(v, 4) for k, v in test["channel_acc"].items()},
            # Walls and floor are most cells; does the decoding show the agent where it is?
            "agent_accuracy": round(test["agent"], 4),
        },
        "best_val_neg_elbo": round(-state.best_score, 4),
        "best_epoch": state.best_epoch,
        "epochs_run": state.epoch,
        "stopped_early": state.epoch < params.epochs,
        "train_frames": objective.train_size,
        "train_frames_seen": state.samples,
        "network": cfg.to_dict(),
        "differences_from_public_code": ["the public code has no VAE; trunk as the TDC's"] + PAPER_CODE_DIFFERENCES[:2],
        "choices_the_paper_leaves_open": [
            "decoder: Linear to C/2 x W x W, two conv-BN-ReLU blocks, 1x1 conv (networks.VAE explains why)",
            f"Adam lr {params.lr} (the paper gives the TDC's, 1e-4, not the VAE's)",
            f"KL weight warmed up over {params.kl_warmup_epochs} epochs; scores are the true ELBO",
        ]
        + (
            [f"the agent's cell weighs {params.agent_weight:g}x in the training reconstruction (not the ELBO)"]
            if params.agent_weight != 1.0
            else []
        ),  # fmt: skip
        "timing": {
            "train_seconds": round(state.seconds, 1),
            "frames_per_second": round(state.samples / max(state.seconds, 1e-9), 1),
            **runtime.describe(),
        },
    }
    info = {"dataset": dataset.model_dump(), "params": params.model_dump(), "best_epoch": state.best_epoch}
    title = f"VAE test frames and their decodings, {dataset.grid_size}x{dataset.grid_size} x{dataset.mazes}"
    picture = lambda folder: reconstruction_png(folder / "reconstructions.png", model, objective, title)  # noqa: E731
    write_stage_outputs(out_path, model, cfg, info, report_dir, state.history, metrics, resume, picture)
    return metrics


def main(argv: list[str] | None = None) -> None:
    parser = stage_parser(__doc__)
    args = parser.parse_args(argv)
    params = load_params(args.params)
    name, paths = args.dataset, DatasetPaths(args.dataset)
    metrics = run_vae(
        params.dataset(name),
        params.vae,
        paths.frames,
        paths.pairs,
        paths.encoder("vae"),
        paths.encoder_reports("vae"),
        progress=True,
    )
    t = metrics["test"]
    print(
        f"{name} vae: test -ELBO {t['neg_elbo']}, reconstruction {t['reconstruction_loss']}, cells {t['cell_accuracy']}"
    )


if __name__ == "__main__":
    run_cli(main)
