"""stable-baselines3's `VecEnv` over a gymnasium vector env (the batched maze env, the sequence task).

SB3 does not take gymnasium vector envs, and the two disagree on autoreset:
gymnasium's NEXT_STEP returns the last observation of an episode and resets on
the following step; SB3 wants the reset observation at once, the last one in
`info["terminal_observation"]`, and `info["TimeLimit.truncated"]` on
truncations (so PPO bootstraps them; `bootstrap_truncation=False` leaves it
False, so a time-limit end is terminal, as in the paper's PPO code). The adapter resets ended envs through
`reset(options={"reset_mask": done})` in the same step and reshapes gymnasium's
dict-of-arrays infos into SB3's list of per-env dicts.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices


def _take(obs, i):
    """Env i's observation, copied (the batch arrays are overwritten on reset)."""
    return {k: v[i].copy() for k, v in obs.items()} if isinstance(obs, dict) else obs[i].copy()


def _put(obs, fresh, mask):
    if isinstance(obs, dict):
        for k in obs:
            obs[k][mask] = fresh[k][mask]
    else:
        obs[mask] = fresh[mask]


class SB3VecEnv(VecEnv):
    """`env`: a gymnasium `VectorEnv` with NEXT_STEP autoreset and `reset_mask` support."""

    def __init__(self, env: gymnasium.vector.VectorEnv, bootstrap_truncation: bool = True):
        mode = env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(f"SB3VecEnv needs a vector env with NEXT_STEP autoreset, got {mode!r}")
        self.env = env
        self.bootstrap_truncation = bootstrap_truncation
        self.render_mode = None
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self):
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, infos = self.env.reset(seed=seeds)
        self.reset_infos = self._per_env(infos)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)

    def step_wait(self):
        obs, rewards, terminated, truncated, infos = self.env.step(self._actions)
        done = terminated | truncated
        per_env = self._per_env(infos)
        if done.any():
            for i in np.flatnonzero(done):
                per_env[i]["terminal_observation"] = _take(obs, i)
                per_env[i]["TimeLimit.truncated"] = bool(
                    self.bootstrap_truncation and truncated[i] and not terminated[i]
                )
            fresh, _ = self.env.reset(options={"reset_mask": done.copy()})
            _put(obs, fresh, done)
        return obs, rewards.astype(np.float32), done, per_env

    def _per_env(self, infos: dict[str, Any]) -> list[dict[str, Any]]:
        """gymnasium's {key: array, _key: mask} → one dict per env (nested dicts left out)."""
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key, value in infos.items():
            if key.startswith("_") or isinstance(value, dict):
                continue
            mask = infos.get(f"_{key}", np.ones(self.num_envs, dtype=bool))
            for i in np.flatnonzero(mask):
                out[i][key] = value[i]
        return out

    def close(self) -> None:
        self.env.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        # One vector env holds every sub-env: its attributes are shared.
        return [getattr(self.env, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]


class SingleEnv(gymnasium.Env):
    """Env 0 of a one-env vector env, as a plain gymnasium Env: what SB3's `check_env` takes."""

    def __init__(self, env: gymnasium.vector.VectorEnv):
        if env.num_envs != 1:
            raise ValueError(f"SingleEnv wraps a vector env of 1 env, got {env.num_envs}")
        self.vec = SB3VecEnv(env)
        self.observation_space = env.single_observation_space
        self.action_space = env.single_action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.vec.seed(seed)
        return _take(self.vec.reset(), 0), self.vec.reset_infos[0]

    def step(self, action):
        obs, rewards, dones, infos = self.vec.step(np.array([action]))
        info = infos[0]
        truncated = bool(info.get("TimeLimit.truncated", False))
        terminated = bool(dones[0]) and not truncated
        # On an episode's end a single env returns that episode's last observation.
        last = info["terminal_observation"] if dones[0] else _take(obs, 0)
        return last, float(rewards[0]), terminated, truncated, info
