"""The three rewards of the paper's agents, and the task each one pays.

    sparse   +1 per maze goal (the pure-RL baseline)
    tdc      +1 at each checkpoint of the expert video reached in the TDC's embedding (the paper's method)
    vae      the same in the VAE's embedding
(and any other encoder kind that pays: stages/encoders/kinds.py)

The rule itself (a state pays a checkpoint when its embedding is within τ) is `rule.py`'s kernels;
its plain specification, which they are held to, is `reference.py`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stages.encoders import Encoder, load_encoder
from stages.encoders.kinds import PAYING
from stages.params import DatasetParams, ParamsError, TaskParams, stage_parser
from stages.task.env import MazeSequenceEnv
from stages.task.sequence import MazeSequence

REWARDS = ("sparse", *PAYING)


def reward_encoder(dataset: DatasetParams, reward: str, encoder_path: Path | None) -> Encoder | None:
    """The encoder a reward pays by (None for sparse); a clear error for a bad reward or encoder file."""
    if reward not in REWARDS:
        raise ParamsError(f"reward = {reward!r}: must be one of {list(REWARDS)}")
    return None if reward == "sparse" else load_encoder(encoder_path, "cpu", reward, dataset.grid_size)


def task_env(
    sequence: MazeSequence, encoder: Encoder | None, task: TaskParams, n_envs: int, gamma: float = 0.99
) -> MazeSequenceEnv:
    """The maze-sequence task paid by `encoder`'s checkpoints, or the sparse one where it is None."""
    return MazeSequenceEnv(sequence, n_envs, "sparse" if encoder is None else "embedding", encoder, task, gamma)


def reward_parser(doc: str | None) -> argparse.ArgumentParser:
    """The command line of the per-run stages (agent, evaluate): `<dataset> <reward> [--params F]`."""
    parser = stage_parser(doc)
    parser.add_argument("reward", choices=REWARDS)
    return parser
