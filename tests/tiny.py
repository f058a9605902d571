"""Tiny inputs for the stage tests: a demos dataset from the real demos stage, untrained encoder files, and
the tiny dataset, agent and task that the agent-playing tests train on."""

from pathlib import Path

import torch

from stages.demos import run_demos
from stages.encoders import save_encoder
from stages.encoders.kinds import build_network
from stages.encoders.networks import NetConfig
from stages.params import AgentParams, DatasetParams, DemosParams, PolicyParams, TaskParams

#: 30 small 8×8 mazes; an agent of 128 steps and a few-unit net; 20 steps allowed to the next checkpoint.
DATASET = DatasetParams(grid_size=8, mazes=30, min_rooms=1, max_rooms=2, seed=7)
AGENT = AgentParams(
    total_timesteps=128, n_envs=2, n_steps=32, n_minibatches=2, n_epochs=1,
    policy=PolicyParams(channels=[4, 8], hidden=16, goal_features=8, net_arch=[16]),
)  # fmt: skip
TASK = TaskParams(time_limit=20)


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
