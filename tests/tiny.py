"""Tiny inputs for the stage tests: a demos dataset from the real demos stage, untrained encoder files, and
the tiny dataset, agent and task that the agent-playing tests train on."""

from pathlib import Path

import torch
import yaml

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
ROOT = Path(__file__).resolve().parents[1]


def tiny_params(datasets: dict[str, dict]) -> dict:
    """The project's params.yaml with `datasets` and every stage sized for tests (encoders of one epoch,
    the agent of AGENT, a one-seed evaluation), as a dict ready to dump."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    encoder = {"epochs": 1, "val_size": 200, "channels": 4, "threads": 1}
    params["datasets"], params["tdc_by_dataset"] = datasets, {name: {} for name in datasets}
    params["demos"]["image_mazes"] = 1
    params["pairs"].update(sizes={"train": 2000, "val": 500, "test": 500}, shard_rows=1000)
    params["tdc"].update(encoder, epoch_size=500, embedding_dim=8)
    params["vae"].update(encoder, epoch_size=200, latent_dim=4, kl_warmup_epochs=0)
    params["analysis"].update(mazes=2, triplets_per_maze=100, pairs=200, pca_mazes=1)
    sizes = {"total_timesteps", "n_envs", "n_steps", "n_minibatches", "n_epochs"}
    params["agent"].update(AGENT.model_dump(include=sizes), threads=1)
    net = {"channels", "hidden", "goal_features", "net_arch"}
    params["agent"]["policy"].update(AGENT.policy.model_dump(include=net))
    params["evaluate"].update(seeds=1, train_mazes=3, heldout_mazes=2, gif_mazes=1, image_tile_px=4)
    return params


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
