"""Tiny inputs for the stage tests: a demos dataset from the real demos stage, untrained encoder files."""

from pathlib import Path

import torch

from stages.demos import run_demos
from stages.encoders import save_encoder
from stages.encoders.kinds import build_network
from stages.encoders.networks import NetConfig
from stages.params import DatasetParams, DemosParams


def write_demos(root: Path, name: str, dataset: DatasetParams) -> Path:
    """`root/name/` holding the dataset's demos (no PNG images); its report beside it."""
    run_demos(dataset, DemosParams(image_mazes=0), root / name, root / f"{name}.json")
    return root / name


def write_encoder(path: Path, kind: str, grid_size: int, dim: int) -> Path:
    """An untrained encoder file of `kind` (tdc or vae), 4 channels, `dim`-d, seed 0."""
    cfg = NetConfig(kind=kind, grid_size=grid_size, channels=4, embedding_dim=dim)
    torch.manual_seed(0)
    save_encoder(path, build_network(cfg), cfg, {})
    return path
