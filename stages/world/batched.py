"""The maze world, batched: N mazes held as arrays and stepped at once by numba.

The minigrid reference (`minigrid_env.py`) steps at ~3 000 steps/s; PPO wants
millions of steps per run. `MazeBatch` holds the same dynamics as plain arrays,
and `BatchedRoomsMazeEnv` wraps it as a gymnasium `VectorEnv`, registered as
the `vector_entry_point` of the `MiniGrid-RoomsMaze-*` ids:

    gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")  # this
    gymnasium.make_vec(id, num_envs=N, vectorization_mode="sync")                # minigrid

The two agree exactly, step by step (tests/test_batched.py): same mazes for the
same seeds (both call `generate_layout` on the generator gymnasium's
`reset(seed=)` makes), same observations, rewards (1 − 0.9·step/max_steps, in
float64), terminations, truncations, and `SyncVectorEnv`'s seed and autoreset
rules.

What minigrid's step does in this world, and so what the kernel does:
    left/right   turn (direction −1 / +1 mod 4)
    forward      move onto an empty cell, an open door or the goal; the goal ends
                 the episode with the reward
    toggle       open or close the door in front (doors are never locked);
                 toggling a wall, floor or the goal does nothing
    pickup, drop, done   nothing (there is nothing to pick up, nothing carried)
    every step   step_count += 1; truncated once step_count ≥ max_steps
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from stages.world.maze import (
    COLOR_RED,
    DIR_TO_VEC,
    DOOR_OPEN,
    MAX_DOORS,
    OBJ_AGENT,
    OBJ_DOOR,
    OBJ_EMPTY,
    OBJ_GOAL,
    MazeLayout,
    check_rooms,
    generate_layout,
)

NUM_ACTIONS = 7  # minigrid's Actions: left, right, forward, pickup, drop, toggle, done
LEFT, RIGHT, FORWARD, TOGGLE = 0, 1, 2, 5


# ---------------------------------------------------------------- numba core


@numba.njit(cache=True)
def _step_mazes(
    cells, obs, pos, direction, step_count, actions, active, max_steps, dir_vec, rewards, terminated, truncated
):
    """Step every maze i with active[i]; write rewards/terminated/truncated[i].

    cells uint8[N, W, W, 3]: the grid encoding without the agent (doors' state
    live here); obs uint8[N, W, W, 3]: cells with the agent drawn in, kept up to
    date cell by cell rather than recomputed (two cells change per step at most).
    """
    for i in range(actions.shape[0]):
        if not active[i]:
            continue
        step_count[i] += 1
        x, y, d = pos[i, 0], pos[i, 1], direction[i]
        a = actions[i]
        reward = 0.0
        term = False
        if a == 0:
            d = (d + 3) % 4
        elif a == 1:
            d = (d + 1) % 4
        elif a == 2 or a == 5:
            fx, fy = x + dir_vec[d, 0], y + dir_vec[d, 1]
            obj = cells[i, fx, fy, 0]
            if a == 2:
                if obj == OBJ_EMPTY or obj == OBJ_GOAL or (obj == OBJ_DOOR and cells[i, fx, fy, 2] == DOOR_OPEN):
                    obs[i, x, y, 0] = cells[i, x, y, 0]
                    obs[i, x, y, 1] = cells[i, x, y, 1]
                    obs[i, x, y, 2] = cells[i, x, y, 2]
                    x, y = fx, fy
                if obj == OBJ_GOAL:
                    term = True
                    reward = 1.0 - 0.9 * (step_count[i] / max_steps)
            elif obj == OBJ_DOOR:  # toggle: open ↔ closed (state 0 ↔ 1)
                cells[i, fx, fy, 2] ^= 1
                obs[i, fx, fy, 2] = cells[i, fx, fy, 2]
        pos[i, 0], pos[i, 1], direction[i] = x, y, d
        obs[i, x, y, 0] = OBJ_AGENT
        obs[i, x, y, 1] = COLOR_RED
        obs[i, x, y, 2] = d
        rewards[i] = reward
        terminated[i] = term
        truncated[i] = step_count[i] >= max_steps


@numba.njit(cache=True)
def _door_masks(cells, door_pos, num_doors, out):
    """out[i] = bit k set where door k of maze i is open."""
    for i in range(cells.shape[0]):
        m = 0
        for k in range(num_doors[i]):
            if cells[i, door_pos[i, k, 0], door_pos[i, k, 1], 2] == DOOR_OPEN:
                m |= 1 << k
        out[i] = m


class MazeBatch:
    """The state of N mazes as arrays, and the numba step over them.

    Shared by the gymnasium vector env below and the maze-sequence task, which
    differ only in where the next maze comes from.
    """

    def __init__(self, num_envs: int, size: int, max_steps: int):
        n, w = num_envs, size
        self.num_envs, self.size, self.max_steps = n, size, max_steps
        self.cells = np.zeros((n, w, w, 3), dtype=np.uint8)
        self.obs = np.zeros((n, w, w, 3), dtype=np.uint8)
        self.pos = np.zeros((n, 2), dtype=np.int64)
        self.direction = np.zeros(n, dtype=np.int64)
        self.step_count = np.zeros(n, dtype=np.int64)
        self.door_pos = np.zeros((n, MAX_DOORS, 2), dtype=np.int64)
        self.num_doors = np.zeros(n, dtype=np.int64)
        self.rewards = np.zeros(n, dtype=np.float64)
        self.terminated = np.zeros(n, dtype=np.bool_)
        self.truncated = np.zeros(n, dtype=np.bool_)

    def load(self, i: int, start_obs: np.ndarray, start_pos, start_dir: int, doors: np.ndarray) -> None:
        """Put maze i in its start state; `start_obs` is `MazeLayout.encode()` of it."""
        x, y = int(start_pos[0]), int(start_pos[1])
        self.obs[i] = start_obs
        self.cells[i] = start_obs
        self.cells[i, x, y] = (OBJ_EMPTY, 0, 0)  # the start cell is floor (room 0's interior)
        self.pos[i] = (x, y)
        self.direction[i] = start_dir
        self.step_count[i] = 0
        self.num_doors[i] = len(doors)
        self.door_pos[i, : len(doors)] = doors

    def load_layout(self, i: int, layout: MazeLayout) -> None:
        self.load(i, layout.encode(), layout.start_pos, layout.start_dir, layout.doors)

    def step(self, actions: np.ndarray, active: np.ndarray) -> None:
        """Step the mazes where `active`; results in rewards/terminated/truncated (0/False elsewhere)."""
        self.rewards[:] = 0.0
        self.terminated[:] = False
        self.truncated[:] = False
        _step_mazes(
            self.cells,
            self.obs,
            self.pos,
            self.direction,
            self.step_count,
            actions,
            active,
            self.max_steps,
            DIR_TO_VEC,
            self.rewards,
            self.terminated,
            self.truncated,
        )

    def door_masks(self) -> np.ndarray:
        """int64[N]: which doors of each maze are open (bit k = door k)."""
        out = np.empty(self.num_envs, dtype=np.int64)
        _door_masks(self.cells, self.door_pos, self.num_doors, out)
        return out


@numba.njit(cache=True)
def _first_unknown_action(actions, num_actions):
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] >= num_actions:
            return i
    return -1


def check_actions(actions, num_envs: int) -> np.ndarray:
    """int64[N] actions, or ValueError naming what is wrong (minigrid raises on unknown actions too)."""
    a = actions if isinstance(actions, np.ndarray) and actions.dtype == np.int64 else np.asarray(actions)
    if a.shape != (num_envs,) or a.dtype.kind not in "iu":
        raise ValueError(f"actions must be {num_envs} integers, got {a.dtype} array of shape {a.shape}")
    a = a.astype(np.int64, copy=False)
    bad = _first_unknown_action(a, NUM_ACTIONS)  # numba: a numpy min/max pair costs more than the step
    if bad >= 0:
        raise ValueError(f"Unknown action: {a[bad]} (minigrid actions are 0..{NUM_ACTIONS - 1})")
    return a


# ---------------------------------------------------------------- gymnasium VectorEnv


class BatchedRoomsMazeEnv(VectorEnv):
    """`MiniGrid-RoomsMaze-*` × num_envs, as one gymnasium VectorEnv.

    Seeds as `SyncVectorEnv`: `reset(seed=s)` seeds env i with s + i, a list
    seeds env i with its entry (None: keep the env's generator), no seed keeps
    each env's generator (a fresh random one at the first reset). Each env's
    generator then draws its next mazes on autoreset, as minigrid's does.
    Autoreset modes as `SyncVectorEnv` (default NEXT_STEP: the step after an
    episode ends resets that env, ignores its action, and returns reward 0).
    """

    def __init__(
        self,
        num_envs: int = 1,
        size: int = 8,
        min_rooms: int = 1,
        max_rooms: int = 2,
        max_steps: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        check_rooms(size, min_rooms, max_rooms)
        self.size, self.min_rooms, self.max_rooms = size, min_rooms, max_rooms
        self.max_steps = max_steps if max_steps is not None else 4 * size * size
        self.num_envs = num_envs
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        self.single_observation_space = spaces.Box(0, 255, (size, size, 3), dtype=np.uint8)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.batch = MazeBatch(num_envs, size, self.max_steps)
        #: Per-env generator, as each minigrid env's `np_random`.
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self.layouts: list[MazeLayout | None] = [None] * num_envs
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)
        self._all = np.ones(num_envs, dtype=np.bool_)

    def _reset_env(self, i: int, seed: int | None = None) -> None:
        # gymnasium.Env.reset(seed=): reseed if given, else keep (or lazily create) the generator.
        if seed is not None:
            self.rngs[i], _ = seeding.np_random(seed)
        elif self.rngs[i] is None:
            self.rngs[i], _ = seeding.np_random()
        layout = generate_layout(self.rngs[i], self.size, self.min_rooms, self.max_rooms)
        self.layouts[i] = layout
        self.batch.load_layout(i, layout)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(
                f"If seeds are passed as a list the length must match num_envs={self.num_envs} "
                f"but got length={len(seeds)}."
            )
        mask = self._all
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
            if not mask.any():
                raise ValueError("options['reset_mask'] must contain at least one True value")
        for i in np.flatnonzero(mask):
            self._reset_env(int(i), seeds[i])
        self._autoreset[mask] = False
        return self.batch.obs.copy(), {}

    def step(self, actions):
        actions = check_actions(actions, self.num_envs)
        b, infos = self.batch, {}
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = self._autoreset
            if resetting.any():
                for i in np.flatnonzero(resetting):
                    self._reset_env(int(i))
            b.step(actions, ~resetting)
        elif self.autoreset_mode == AutoresetMode.DISABLED:
            if self._autoreset.any():
                raise RuntimeError(
                    f"autoreset_mode=DISABLED: envs {np.flatnonzero(self._autoreset).tolist()} ended; reset them first"
                )
            b.step(actions, self._all)
        else:  # SAME_STEP: reset at once, the last observation goes in info["final_obs"]
            b.step(actions, self._all)
            for i in np.flatnonzero(b.terminated | b.truncated):
                infos = self._add_info(infos, {"final_obs": b.obs[i].copy(), "final_info": {}}, int(i))
                self._reset_env(int(i))
        self._autoreset = b.terminated | b.truncated
        return b.obs.copy(), b.rewards.copy(), b.terminated.copy(), b.truncated.copy(), infos
