"""An agent run's resume folder, `.resume/` beside its model: everything an uninterrupted run would have at
a rollout boundary, so that a run killed there and resumed ends with the same model bytes.

    model.zip   the PPO model (weights, optimiser, step count; stages/agent/model_file.py: no pickle)
    state.npz   the envs' places in their episodes, PPO's last observation and episode starts, the
                training log's running returns and window of ended episodes, the torch and numpy
                random streams (arrays only: read with allow_pickle=False)
    state.json  the fingerprint of the run's inputs, the curve rows and time spent so far

The folder is replaced whole (`atomic_dir`), so the three files always belong together.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO

from stages.agent.model_file import load_model, save_model
from stages.atomic import atomic_dir, write_json


@dataclass
class Resumed:
    """A resume folder read back: the model with its env state set, and what the training log continues."""

    model: PPO
    rows: list[dict]
    spent: dict
    returns: np.ndarray
    recent: list[tuple[int, int, float, float, int]]
    arrays: dict[str, np.ndarray]

    def restore_random_streams(self) -> None:
        """The torch and numpy generators as they were; call last, once nothing else will draw before training."""
        torch.set_rng_state(torch.from_numpy(self.arrays["torch_rng"]))
        pos, has_gauss, cached = self.arrays["numpy_rng_extra"].tolist()
        np.random.set_state(("MT19937", self.arrays["numpy_rng_keys"], int(pos), int(has_gauss), cached))


def save_resume(folder: Path, model: PPO, sequence_env, log, meta: dict) -> None:
    """Write the resume folder (between an update and the next rollout). `sequence_env`: the MazeSequenceEnv
    the model steps; `log`: its TrainingLog; `meta`: fingerprint, rows, spent (JSON)."""
    arrays = {f"env_{k}": v for k, v in sequence_env.get_state().items()}
    arrays.update({f"obs_{k}": v for k, v in model._last_obs.items()})
    arrays["episode_starts"] = np.asarray(model._last_episode_starts)
    arrays["returns"] = np.asarray(log._returns, dtype=np.float64)
    arrays["recent"] = np.array(list(log.recent), dtype=np.float64).reshape(-1, 5)
    arrays["torch_rng"] = torch.get_rng_state().numpy()
    _, keys, pos, has_gauss, cached = np.random.get_state()
    arrays["numpy_rng_keys"] = keys
    arrays["numpy_rng_extra"] = np.array([pos, has_gauss, cached], dtype=np.float64)
    with atomic_dir(folder) as tmp:
        save_model(model, tmp / "model.zip")
        with open(tmp / "state.npz", "wb") as f:
            np.savez(f, **arrays)
        write_json(tmp / "state.json", meta)


def load_resume(folder: Path, fingerprint: str, env, device: str) -> Resumed | None:
    """The run saved in `folder` if it is this run's (`fingerprint`), with `env` (the SB3VecEnv over the
    sequence task) set to its state; None if there is none or it is another run's. A broken folder raises
    (InputError, ValueError, KeyError, OSError): the caller discards it."""
    if not (folder / "state.json").exists():
        return None
    meta = json.loads((folder / "state.json").read_text())
    if meta.get("fingerprint") != fingerprint:
        return None
    model = load_model(folder / "model.zip", env=env, device=device)
    with np.load(folder / "state.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    env.env.set_state({k[4:]: v for k, v in arrays.items() if k.startswith("env_")})
    model._last_obs = {k[4:]: v for k, v in arrays.items() if k.startswith("obs_")}
    model._last_episode_starts = arrays["episode_starts"]
    recent = [(int(s), int(c), float(m), float(r), int(p)) for s, c, m, r, p in arrays["recent"]]
    return Resumed(model, meta["rows"], meta["spent"], arrays["returns"], recent, arrays)


def discard_resume(folder: Path) -> None:
    shutil.rmtree(folder, ignore_errors=True)
