"""The maze world, batched: N mazes held as arrays and stepped at once by numba.

The minigrid reference (`minigrid_env.py`) steps at thousands of steps a second; PPO wants
millions of steps per run. `MazeBatch` holds the same dynamics as plain arrays,
and `BatchedRoomsMazeEnv` wraps it as a gymnasium `VectorEnv`, registered as
the `vector_entry_point` of the `MiniGrid-RoomsMaze-*` ids:

    gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")  # this
    gymnasium.make_vec(id, num_envs=N, vectorization_mode="sync")                # minigrid

The two agree exactly, step by step (tests/test_batched.py): same mazes for the
same seeds (minigrid calls `generate_layout` on the generator gymnasium's
`reset(seed=)` makes, this env `layout_kernel.draw_layouts`, its numba twin, on
the same generators), same observations, rewards (1 − 0.9·step/max_steps, in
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

from stages.world.layout_kernel import (
    GOAL_X,
    GOAL_Y,
    MAX_ROOMS,
    MAX_SIZE,
    NUM_ROOMS,
    POSE_LEN,
    START_DIR,
    START_X,
    START_Y,
    as_layout,
    bit_source,
    capacity_table,
    draw_layouts,
    layout_arrays,
)
from stages.world.maze import (
    COLOR_GREEN,
    COLOR_GREY,
    COLOR_RED,
    DIR_TO_VEC,
    DOOR_CLOSED,
    DOOR_OPEN,
    MAX_DOORS,
    OBJ_AGENT,
    OBJ_DOOR,
    OBJ_EMPTY,
    OBJ_GOAL,
    OBJ_WALL,
    MazeLayout,
    check_rooms,
)

ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "done")  # minigrid's Actions, in order
NUM_ACTIONS = len(ACTION_NAMES)
LEFT, RIGHT, FORWARD, TOGGLE = 0, 1, 2, 5
#: `task.actions` → the world's actions a policy chooses from, in the policy's order: all seven, or the
#: four that change a maze (the paper's moves and door actions; pickup, drop and done do nothing here).
ACTION_SETS = {"all": tuple(range(NUM_ACTIONS)), "maze": (LEFT, RIGHT, FORWARD, TOGGLE)}


# ---------------------------------------------------------------- numba core
#
# Kernels hold the dynamics, each one loop over all mazes: `step_mazes` moves
# them, `load_mazes` (from tables of start states) and `_load_layouts` (from
# drawn layouts) put mazes in their start state. The gymnasium env below calls
# them from Python, the maze-sequence task from its own step kernel
# (stages/task/rule.py, once per step; `jit.depends_on` recompiles it when
# this file changes). Inside them, the work per maze is written out rather than
# put in helpers taking arrays: numba passes every array of a call with a
# reference count update, which per maze and step would cost more than the step itself.
# (`_load_layouts` calls `_encode_layout` per maze, but only on resets.)

#: Columns of `MazeBatch.state`, int64[N, 6], the small integers of each maze in one kernel argument:
#: the agent's cell and direction and the doors open (bit k: door k, in the order of
#: `MazeBatch.door_pos`), the state the expert and the task key on; minigrid's step count; the
#: maze's number of doors.
AGENT_X, AGENT_Y, AGENT_DIR, OPEN_DOORS, STEP_COUNT, NUM_DOORS = range(6)
#: Planes of `MazeBatch.grids` (cells, observations) and rows of the step's `flags`.
CELLS, OBS = 0, 1
TERMINATED, TRUNCATED = 0, 1


@numba.njit(cache=True)
def step_mazes(grids, state, door_pos, actions, ended, max_steps, rewards, flags):
    """Step every maze i with ended[i] False (the others are being reset and stand still).

    grids uint8[2, N, W, W, 3]: grids[CELLS] the grid encoding without the
    agent (doors' state live here), grids[OBS] the same with the agent drawn
    in, kept up to date cell by cell rather than recomputed (two cells change
    per step at most); state[:, OPEN_DOORS] follows the toggles (the task
    keys its cache on it; reading it from the cells would cost every step).
    flags bool[2, N]: terminated, truncated. On return
    ended[i] = terminated[i] or truncated[i]. Returns (the index of the first
    unknown action, checked before any maze moves, or -1; the number of mazes
    that ended). One call does what five numpy calls would, each costing about
    as much as the step itself; each array argument costs dispatch time, hence
    the packed grids, state and flags.
    """
    cells, obs = grids[CELLS], grids[OBS]
    terminated, truncated = flags[TERMINATED], flags[TRUNCATED]
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] >= NUM_ACTIONS:
            return i, 0
    num_ended = 0
    for i in range(actions.shape[0]):
        reward, term = 0.0, False
        if ended[i]:
            rewards[i], terminated[i], truncated[i], ended[i] = 0.0, False, False, False
            continue
        state[i, STEP_COUNT] += 1
        steps = state[i, STEP_COUNT]
        x, y, d = state[i, AGENT_X], state[i, AGENT_Y], state[i, AGENT_DIR]
        a = actions[i]
        if a == LEFT:
            d = (d + 3) % 4
        elif a == RIGHT:
            d = (d + 1) % 4
        elif a == FORWARD or a == TOGGLE:
            fx, fy = x + DIR_TO_VEC[d, 0], y + DIR_TO_VEC[d, 1]
            obj = cells[i, fx, fy, 0]
            if a == FORWARD:
                if obj == OBJ_EMPTY or obj == OBJ_GOAL or (obj == OBJ_DOOR and cells[i, fx, fy, 2] == DOOR_OPEN):
                    obs[i, x, y, 0] = cells[i, x, y, 0]
                    obs[i, x, y, 1] = cells[i, x, y, 1]
                    obs[i, x, y, 2] = cells[i, x, y, 2]
                    x, y = fx, fy
                if obj == OBJ_GOAL:
                    term = True
                    reward = 1.0 - 0.9 * (steps / max_steps)
            elif obj == OBJ_DOOR:  # toggle: open ↔ closed (state 0 ↔ 1)
                cells[i, fx, fy, 2] ^= 1
                obs[i, fx, fy, 2] = cells[i, fx, fy, 2]
                # Its bit: the maze's doors come first in door_pos, so the first match is this door.
                for k in range(door_pos.shape[1]):
                    if door_pos[i, k, 0] == fx and door_pos[i, k, 1] == fy:
                        state[i, OPEN_DOORS] ^= 1 << k
                        break
        state[i, AGENT_X], state[i, AGENT_Y], state[i, AGENT_DIR] = x, y, d
        obs[i, x, y, 0] = OBJ_AGENT
        obs[i, x, y, 1] = COLOR_RED
        obs[i, x, y, 2] = d
        trunc = steps >= max_steps
        rewards[i], terminated[i], truncated[i], ended[i] = reward, term, trunc, term or trunc
        num_ended += term or trunc
    return -1, num_ended


@numba.njit(cache=True)
def load_mazes(cells, obs, state, door_pos, envs, which, start_obs, start, doors):
    """Put maze envs[j] in the start state of maze which[j] of the tables after them.

    start_obs uint8[K, W, W, 3]: each maze's start state, agent drawn in; start int64[K, ≥ 4]: the
    agent's (x, y, direction) there and the maze's number of doors (later columns are the caller's);
    doors int64[K, MAX_DOORS, 2].
    """
    # Flat rows and a plain loop: numba's `obs[i] = start_obs[m]` (a generic strided copy with an
    # overlap check) or nested loops are several times slower, and the sequence task loads a maze
    # on most steps.
    size = obs.shape[1] * obs.shape[2] * obs.shape[3]
    flat_obs, flat_cells = obs.reshape(obs.shape[0], size), cells.reshape(cells.shape[0], size)
    flat_start = start_obs.reshape(start_obs.shape[0], size)
    for j in range(envs.shape[0]):
        i, m = envs[j], which[j]
        x, y = start[m, 0], start[m, 1]
        for q in range(size):
            flat_obs[i, q] = flat_cells[i, q] = flat_start[m, q]
        cells[i, x, y, 0], cells[i, x, y, 1], cells[i, x, y, 2] = OBJ_EMPTY, 0, 0  # the start cell is floor
        state[i, AGENT_X], state[i, AGENT_Y], state[i, AGENT_DIR] = x, y, start[m, 2]
        state[i, STEP_COUNT], state[i, NUM_DOORS] = 0, start[m, 3]
        open_doors = 0
        for k in range(doors.shape[1]):
            door_pos[i, k, 0], door_pos[i, k, 1] = doors[m, k, 0], doors[m, k, 1]
            if k < start[m, 3] and start_obs[m, doors[m, k, 0], doors[m, k, 1], 2] == DOOR_OPEN:
                open_doors |= 1 << k
        state[i, OPEN_DOORS] = open_doors


@numba.njit(cache=True)
def _encode_layout(enc, rooms, doors, door_colors, goal_x, goal_y, sx, sy, sd):
    """`MazeLayout.encode()` into enc uint8[W, W, 3], in a fraction of `encode()`'s time.

    Every cell a wall, then the rooms' interiors floor, the doors closed, the
    goal, the agent; tests/test_batched.py holds it equal to `encode()`.
    """
    enc[:, :, 0], enc[:, :, 1], enc[:, :, 2] = OBJ_WALL, COLOR_GREY, 0
    for r in range(rooms.shape[0]):
        x0, y0, w, h = rooms[r, 0], rooms[r, 1], rooms[r, 2], rooms[r, 3]
        enc[x0 : x0 + w, y0 : y0 + h, 0] = OBJ_EMPTY
        enc[x0 : x0 + w, y0 : y0 + h, 1] = 0
    for k in range(doors.shape[0]):
        enc[doors[k, 0], doors[k, 1], 0] = OBJ_DOOR
        enc[doors[k, 0], doors[k, 1], 1] = door_colors[k]
        enc[doors[k, 0], doors[k, 1], 2] = DOOR_CLOSED
    enc[goal_x, goal_y, 0], enc[goal_x, goal_y, 1] = OBJ_GOAL, COLOR_GREEN
    enc[sx, sy, 0], enc[sx, sy, 1], enc[sx, sy, 2] = OBJ_AGENT, COLOR_RED, sd


@numba.njit(cache=True)
def _load_layouts(cells, obs, state, door_pos, envs, rooms, doors, colors, pose):
    """Put maze envs[j] in the start state of the layout in row envs[j] of the tables after them.

    The tables are `layout_kernel.draw_layout`'s four arrays with a leading env axis.
    """
    for j in range(envs.shape[0]):
        i = envs[j]
        r = pose[i, NUM_ROOMS]
        x, y, d = pose[i, START_X], pose[i, START_Y], pose[i, START_DIR]
        _encode_layout(
            obs[i], rooms[i, :r], doors[i, : r - 1], colors[i, : r - 1], pose[i, GOAL_X], pose[i, GOAL_Y], x, y, d
        )
        cells[i] = obs[i]
        cells[i, x, y, 0], cells[i, x, y, 1], cells[i, x, y, 2] = OBJ_EMPTY, 0, 0  # the start cell is floor
        state[i, AGENT_X], state[i, AGENT_Y], state[i, AGENT_DIR] = x, y, d
        state[i, OPEN_DOORS], state[i, STEP_COUNT], state[i, NUM_DOORS] = 0, 0, r - 1  # its doors shut
        door_pos[i] = doors[i]


class MazeBatch:
    """The state of N mazes as arrays; the kernels above move and load them.

    Shared by the gymnasium vector env below and the maze-sequence task, which
    differ only in where the next maze comes from; both step it with `step_mazes`.
    """

    def __init__(self, num_envs: int, size: int, max_steps: int):
        n, w = num_envs, size
        self.num_envs, self.size, self.max_steps = n, size, max_steps
        #: cells and obs in one array (one kernel argument); `cells` and `obs` are views of it.
        self.grids = np.zeros((2, n, w, w, 3), dtype=np.uint8)
        self.cells, self.obs = self.grids[CELLS], self.grids[OBS]
        #: Columns AGENT_X … NUM_DOORS per maze; `pos`, `direction`, `open_doors`, `step_count` and
        #: `num_doors` are views of it.
        self.state = np.zeros((n, 6), dtype=np.int64)
        self.pos = self.state[:, AGENT_X : AGENT_Y + 1]
        self.direction, self.open_doors = self.state[:, AGENT_DIR], self.state[:, OPEN_DOORS]
        self.step_count, self.num_doors = self.state[:, STEP_COUNT], self.state[:, NUM_DOORS]
        self.door_pos = np.zeros((n, MAX_DOORS, 2), dtype=np.int64)

    def load(self, envs: np.ndarray, which: np.ndarray, start_obs, start, doors) -> None:
        """Put mazes envs in the start states which of the tables (see `load_mazes`)."""
        load_mazes(self.cells, self.obs, self.state, self.door_pos, envs, which, start_obs, start, doors)

    def load_layouts(self, envs: np.ndarray, rooms, doors, colors, pose) -> None:
        """Put mazes envs in the start states of the layouts in their rows of the tables (`_load_layouts`)."""
        _load_layouts(self.cells, self.obs, self.state, self.door_pos, envs, rooms, doors, colors, pose)

    def load_layout(self, i: int, layout: MazeLayout) -> None:
        """Put maze i in the start state of `layout`."""
        tables = []
        for a in layout_arrays(layout):  # row i of tables, as `_load_layouts` reads them
            tables.append(np.zeros((i + 1, *a.shape), dtype=a.dtype))
            tables[-1][i] = a
        self.load_layouts(np.array([i]), *tables)


def as_actions(actions, num_envs: int) -> np.ndarray:
    """int64[N] actions (no copy when they already are), or ValueError on a wrong shape or dtype.

    Their range is checked inside the step kernel (`step_mazes`).
    """
    if type(actions) is np.ndarray and actions.dtype == np.int64 and actions.shape == (num_envs,):
        return actions
    a = np.asarray(actions)
    if a.shape != (num_envs,) or a.dtype.kind not in "iu":
        raise ValueError(f"actions must be {num_envs} integers, got {a.dtype} array of shape {a.shape}")
    return np.ascontiguousarray(a, dtype=np.int64)


def unknown_action(actions: np.ndarray, i: int) -> ValueError:
    """The error minigrid's step gives too (it raises on unknown actions)."""
    return ValueError(f"Unknown action: {actions[i]} (minigrid actions are 0..{NUM_ACTIONS - 1})")


def check_action_range(actions: np.ndarray) -> None:
    """ValueError on the first action outside 0..NUM_ACTIONS-1 (the step kernels check it themselves)."""
    bad = np.flatnonzero((actions < 0) | (actions >= NUM_ACTIONS))
    if len(bad):
        raise unknown_action(actions, int(bad[0]))


# ---------------------------------------------------------------- gymnasium VectorEnv


class BatchedRoomsMazeEnv(VectorEnv):
    """`MiniGrid-RoomsMaze-*` × num_envs, as one gymnasium VectorEnv.

    Seeds as `SyncVectorEnv`: `reset(seed=s)` seeds env i with s + i, a list
    seeds env i with its entry (None: keep the env's generator), no seed keeps
    each env's generator (a fresh random one at the first reset). Each env's
    generator then draws its next mazes on autoreset, as minigrid's does.
    Autoreset modes as `SyncVectorEnv` (default NEXT_STEP: the step after an
    episode ends resets that env, ignores its action, and returns reward 0).

    Returned arrays are fresh each call, as `SyncVectorEnv`'s: rewards,
    terminations and truncations always; observations unless `copy=False`,
    which (as `SyncVectorEnv(copy=False)`) returns the env's own buffer, which
    the next step or reset overwrites.
    """

    def __init__(
        self,
        num_envs: int = 1,
        size: int = 8,
        min_rooms: int = 1,
        max_rooms: int = 2,
        max_steps: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        copy: bool = True,
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        check_rooms(size, min_rooms, max_rooms)
        if size > MAX_SIZE:
            raise ValueError(f"size = {size}: the batched env draws mazes up to {MAX_SIZE}x{MAX_SIZE}")
        self.size, self.min_rooms, self.max_rooms = size, min_rooms, max_rooms
        self.max_steps = max_steps if max_steps is not None else 4 * size * size
        self.num_envs, self.copy = num_envs, copy
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        self.single_observation_space = spaces.Box(0, 255, (size, size, 3), dtype=np.uint8)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.batch = MazeBatch(num_envs, size, self.max_steps)
        #: Per-env generator, as each minigrid env's `np_random`, and where `draw_layouts` finds
        #: its bit generator (`layout_kernel.bit_source`, kept beside it).
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self._bits = np.zeros((num_envs, 2), dtype=np.int64)
        # The maze each env plays, as `layout_kernel.draw_layout` draws it (a row per env).
        self._rooms = np.zeros((num_envs, MAX_ROOMS, 4), dtype=np.int64)
        self._doors = np.zeros((num_envs, MAX_DOORS, 2), dtype=np.int64)
        self._colors = np.zeros((num_envs, MAX_DOORS), dtype=np.int64)
        self._pose = np.zeros((num_envs, POSE_LEN), dtype=np.int64)
        self._capacity = capacity_table(size)
        self._layouts: dict[int, MazeLayout] = {}  # built on demand (`layouts`)
        #: Envs whose episode ended on the last step (NEXT_STEP resets them on this one).
        self._ended = np.zeros(num_envs, dtype=np.bool_)
        self._num_ended = 0
        self._all = np.ones(num_envs, dtype=np.bool_)

    @property
    def layouts(self) -> list[MazeLayout | None]:
        """The maze each env plays now (None before its first reset), as `generate_layout` gives it."""
        out: list[MazeLayout | None] = []
        for i in range(self.num_envs):
            if i not in self._layouts and self.rngs[i] is not None:
                tables = (self._rooms, self._doors, self._colors, self._pose)
                self._layouts[i] = as_layout(self.size, *(t[i] for t in tables))
            out.append(self._layouts.get(i))
        return out

    def _seed_env(self, i: int, seed: int | None) -> None:
        # gymnasium.Env.reset(seed=): reseed if given, else keep (or lazily create) the generator.
        if seed is not None:
            self.rngs[i], _ = seeding.np_random(seed)
        elif self.rngs[i] is None:
            self.rngs[i], _ = seeding.np_random()
        else:
            return
        self._bits[i] = bit_source(self.rngs[i])

    def _reset_envs(self, envs: np.ndarray) -> None:
        """Draw the next maze of each env in envs from its generator and put it at its start."""
        tables = self._rooms, self._doors, self._colors, self._pose
        # draw_layouts = generate_layout on each env's generator (tests/test_layout_kernel.py).
        failed = draw_layouts(envs, self._bits, self.size, self.min_rooms, self.max_rooms, self._capacity, *tables)
        if failed >= 0:
            raise RuntimeError(
                f"no maze layout could be drawn for env {failed} (rooms {self.min_rooms}..{self.max_rooms})"
            )
        self.batch.load_layouts(envs, *tables)
        if self._layouts:
            for i in envs.tolist():
                self._layouts.pop(i, None)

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
        envs = np.flatnonzero(mask)
        for i in envs.tolist():
            self._seed_env(i, seeds[i])
        self._reset_envs(envs)
        self._ended[mask] = False
        self._num_ended = int(self._ended.sum())
        return (self.batch.obs.copy() if self.copy else self.batch.obs), {}

    def step(self, actions):
        actions = as_actions(actions, self.num_envs)
        b, infos = self.batch, {}
        if self._num_ended:
            if self.autoreset_mode == AutoresetMode.DISABLED:
                raise RuntimeError(
                    f"autoreset_mode=DISABLED: envs {np.flatnonzero(self._ended).tolist()} ended; reset them first"
                )
            if self.autoreset_mode == AutoresetMode.NEXT_STEP:
                check_action_range(actions)  # a bad action changes nothing, reset included
                self._reset_envs(np.flatnonzero(self._ended))
        # Fresh arrays each step, as SyncVectorEnv returns; terminated and truncated are rows of one.
        rewards, flags = np.empty(self.num_envs), np.empty((2, self.num_envs), dtype=np.bool_)
        # The envs just reset (_ended) stand still; _ended then marks those that end now.
        bad, self._num_ended = step_mazes(
            b.grids, b.state, b.door_pos, actions, self._ended, b.max_steps, rewards, flags
        )
        if bad >= 0:
            raise unknown_action(actions, bad)
        if self._num_ended and self.autoreset_mode == AutoresetMode.SAME_STEP:
            # Reset at once; the episode's last observation goes in info["final_obs"].
            ended = np.flatnonzero(self._ended)
            for i in ended.tolist():
                infos = self._add_info(infos, {"final_obs": b.obs[i].copy(), "final_info": {}}, i)
            self._reset_envs(ended)
            self._ended[:] = False
            self._num_ended = 0
        return (b.obs.copy() if self.copy else b.obs), rewards, flags[TERMINATED], flags[TRUNCATED], infos
