"""The maze-sequence task: the paper's "one long video", played by the agent.

Every episode starts at maze 0 of a demos dataset; reaching a maze's goal loads
the next maze, in video order; the episode ends (terminated) after the last
maze's goal. Frame (k + 1)·`checkpoint_every` of the flattened expert video is
checkpoint k, k = 0 … C − 1.

Rewards (`reward=`):
    sparse     +1 per maze goal reached, nothing else (the paper's pure-RL baseline)
    embedding  +1 when ‖φ(s) − φ(next checkpoint)‖₂ < tau for a state s the agent
               visits; the pointer then moves past that checkpoint, so no
               checkpoint pays twice. Plus `goal_reward` per maze goal.

States the agent visits: the state after each action and, on a goal, the next
maze's start state too (in the video the goal frame is followed by the next
maze's first frame, and either may be a checkpoint); the agent's observation
after a goal is that start state. So the expert's own actions visit every frame
of the video and collect every checkpoint. Checkpoints of a maze the agent has
left can never be reached again: on entering maze m the pointer skips to m's
first checkpoint (unpaid).

Time limit: the episode ends (truncated) when `time_limit` steps pass with no
progress: no checkpoint paid and no goal reached (for sparse: no goal reached).

Observation: Dict(grid = uint8[W, W, 3] minigrid full-grid encoding,
goal = float32[d] the next checkpoint's embedding, zeros once none is left);
`sparse` has `grid` only. φ runs once per distinct state (`cache.py`), in few
calls: the first time an agent enters a maze, every state of its start room
(doors closed, the agent anywhere it can walk, any direction) is encoded at
once, in batches of `TABLE_BATCH`; later a new state is encoded with its three
turned twins. An encoder call has a fixed cost several times that of a frame,
and a learning agent starts near random, visiting most of its start room in
its first few hundred steps (README, Speed).

info (gymnasium vector style, a `_key` mask beside each key):
    every step   maze (index in the video), checkpoint (last checkpoint paid, −1 none),
                 maze_steps (steps in the current maze)
    episode end  mazes_solved, max_checkpoint, mean_steps_per_maze (over solved mazes; NaN if none)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from stages.errors import BadFileError, MissingFileError
from stages.jit import depends_on
from stages.records import Frames, read_frames, read_mazes
from stages.task.cache import EMPTY, EmbeddingCache, Encoder, check_embeddings, slot, state_key, state_keys
from stages.world.batched import (
    AGENT_DIR,
    AGENT_X,
    AGENT_Y,
    CELLS,
    NUM_ACTIONS,
    OBS,
    OPEN_DOORS,
    STEP_COUNT,
    MazeBatch,
    _load_mazes,
    _step_mazes,
    as_actions,
    unknown_action,
)
from stages.world.maze import (
    COLOR_RED,
    DIR_TO_VEC,
    MAX_DOORS,
    OBJ_AGENT,
    OBJ_DOOR,
    OBJ_EMPTY,
    OBJ_GOAL,
    read_pose,
)

REWARDS = ("sparse", "embedding")
NO_TRUNCATION = 2**62  # the task's time limit replaces minigrid's max_steps
#: Frames per encoder call when a start room is tabulated: from about this many on a frame costs
#: the least; far larger batches outgrow the CPU caches (README, Speed).
TABLE_BATCH = 64


# ---------------------------------------------------------------- numba kernels
#
# The task's step is one kernel call, `_step`: the maze dynamics
# (`batched._step_mazes`), then `_visit` finds the states to score and the ones
# the cache lacks. Where it lacks none (nearly every step once the start rooms
# are known), `_finish` follows in the same call: `_settle` pays checkpoints and
# goals, moves pointers, runs the time limit and fills the outputs, then the
# maze loads it asks for and the observation copy. Otherwise Python encodes the
# missing states in one batch and calls `_finish` itself. One kernel call
# replaces numpy's many small calls per step; numba's dispatch costs per array
# argument, hence the packed arrays. The kernels call each other once per step,
# not per env (a call passes every array with a reference count update); scalar
# helpers (`cache.state_key`, `pays`) are inlined. `jit.depends_on` recompiles
# the kernels when a kernel of another file they compile in (`cache.py`'s,
# `batched.py`'s) is edited.

#: Columns of `MazeSequenceEnv.episode`, int64[N, 6].
MAZE, POINTER, LAST_PAID, IDLE, SOLVED, SOLVED_STEPS = range(6)
#: Rows of `MazeSequenceEnv._flags`, bool[3, N]: minigrid's terminated (the agent stepped onto its
#: maze's goal) and truncated (unused: the task has its own time limit), as `_step_mazes` fills
#: the first two; and the envs whose episode ended last step (the next one restarts them).
GOAL, MINIGRID_TRUNCATED, RESTART = range(3)
#: A step's fresh outputs, packed (each array argument costs dispatch time): the rows of
#: `scores` float64[2, N], `counts` int64[5, N] and `endings` bool[3, N].
REWARD, MEAN_STEPS = range(2)
MAZES_SOLVED, MAX_CHECKPOINT, INFO_MAZE, INFO_CHECKPOINT, INFO_MAZE_STEPS = range(5)
OUT_TERMINATED, OUT_TRUNCATED, OUT_ENDED = range(3)
#: The column of `MazeSequenceEnv._start` after `_load_mazes`'s four: the start state's cache key.
START_KEY = 4


@numba.njit(cache=True, inline="always")
def _add_miss(table, key, frame, miss_keys, miss_frames, misses):
    """Queue `key` (with its frame) for the encoder unless the cache or the queue has it; the new count."""
    if key == EMPTY or table[slot(table, key)] == key:
        return misses
    for j in range(misses):
        if miss_keys[j] == key:
            return misses
    miss_keys[misses] = key
    miss_frames[misses] = frame
    return misses + 1


@depends_on(slot, state_key)
@numba.njit(cache=True)
def _visit(episode, flags, num_mazes, start, start_obs, grids, state, table, visit, miss_keys, miss_frames):
    """visit[i] = (key of the state env i stepped into, key of the next maze's start state if it reached
    its goal, EMPTY where none; the first one's slot in `table`, so that `_settle` need not probe
    again); the distinct keys the table lacks go to miss_keys/miss_frames (room for 5 per env).
    Returns how many.

    A new state brings its three turned twins along (same cell and doors, the other directions; the
    key's last digit, the frame's agent cell): an agent turns often, and one encoder call of four
    frames costs far less than the four calls they would otherwise take.
    """
    obs = grids[OBS]
    size = obs.shape[1]
    misses = 0
    for i in range(flags.shape[1]):
        visit[i, 0] = visit[i, 1] = EMPTY
        if flags[RESTART, i]:
            continue
        m = episode[i, MAZE]
        if flags[GOAL, i] and m + 1 < num_mazes:
            visit[i, 1] = start[m + 1, START_KEY]
            misses = _add_miss(table, visit[i, 1], start_obs[m + 1], miss_keys, miss_frames, misses)
        x, y, d = state[i, AGENT_X], state[i, AGENT_Y], state[i, AGENT_DIR]
        key = state_key(m, state[i, OPEN_DOORS], x, y, d, size)
        h = slot(table, key)
        visit[i, 0], visit[i, 2] = key, h
        if table[h] != key:  # a new state: queue it with its turned twins
            for turn in range(4):
                before = misses
                misses = _add_miss(table, key - d + (d + turn) % 4, obs[i], miss_keys, miss_frames, misses)
                if misses > before:
                    miss_frames[misses - 1, x, y, 2] = (d + turn) % 4
    return misses


@numba.njit(cache=True, inline="always")
def pays(embedding, checkpoint, tau2):
    """The embedding reward's rule: a state pays the next checkpoint when ‖φ(s) − φ(checkpoint)‖² < τ²
    (float32[d] each). It stops summing once past τ²: with the paper's tiny τ, at the first entries."""
    d2 = 0.0
    for c in range(embedding.shape[0]):
        diff = embedding[c] - checkpoint[c]
        d2 += diff * diff
        if d2 >= tau2:
            return False
    return d2 < tau2


@depends_on(slot, pays)
@numba.njit(cache=True)
def _settle(
    episode, flags, state, visit, table, rows, store, checkpoint_emb, first_checkpoint,
    num_mazes, tau2, time_limit, goal_pay, embedding, scores, counts, endings, loads, goal_obs, tabulated,
):  # fmt: skip
    """Rewards, pointers, hand-overs, time limit, infos and episode-end figures of one step, into the
    rows of scores, counts, endings; flags[RESTART, i] is set where env i's episode ends now (the next
    step restarts it). Returns (how many mazes to load: loads[0, :k] gets maze loads[1, :k]; how many
    of those loads are of mazes not `tabulated` yet; how many episodes ended)."""
    num_checkpoints = checkpoint_emb.shape[0] - 1  # its last row is the zero "goal" past the end
    k = ends = fresh = 0
    for i in range(flags.shape[1]):
        r, term, trunc, loaded = 0.0, False, False, False
        if flags[RESTART, i]:  # NEXT_STEP autoreset: the sequence starts again; the action was ignored
            episode[i, MAZE] = episode[i, POINTER] = episode[i, IDLE] = 0
            episode[i, SOLVED] = episode[i, SOLVED_STEPS] = 0
            episode[i, LAST_PAID] = -1
            loads[0, k], loads[1, k], loaded = i, 0, True
            fresh += not tabulated[0]
            k += 1
        else:
            progress = False
            # v = 0: the state the agent stepped into; v = 1: on a goal, the next maze's start state
            # (it follows the goal in the video).
            for v in range(2):
                if v == 1:
                    if not flags[GOAL, i]:
                        break
                    r += goal_pay  # the agent stepped onto its maze's goal
                    progress = True
                    episode[i, SOLVED] += 1
                    episode[i, SOLVED_STEPS] += state[i, STEP_COUNT]
                    m = episode[i, MAZE] + 1
                    if m == num_mazes:
                        term = True
                        break
                    episode[i, MAZE] = m
                    loads[0, k], loads[1, k], loaded = i, m, True
                    fresh += not tabulated[m]
                    k += 1
                    episode[i, POINTER] = max(episode[i, POINTER], first_checkpoint[m])
                # Pay the next checkpoint if this state is within tau of it; the pointer moves past it.
                p, key = episode[i, POINTER], visit[i, v]
                if not embedding or key == EMPTY or p >= num_checkpoints:
                    continue
                h = visit[i, 2] if v == 0 else slot(table, key)
                if table[h] != key:  # a state that was new: encoded since, its slot changed (or the table grew)
                    h = slot(table, key)
                if pays(store[rows[h]], checkpoint_emb[p], tau2):
                    episode[i, LAST_PAID], episode[i, POINTER] = p, p + 1
                    r += 1.0
                    progress = True
            episode[i, IDLE] = 0 if progress else episode[i, IDLE] + 1
            trunc = not term and episode[i, IDLE] >= time_limit
        done = term or trunc
        scores[REWARD, i] = r
        endings[OUT_TERMINATED, i], endings[OUT_TRUNCATED, i], endings[OUT_ENDED, i] = term, trunc, done
        flags[RESTART, i] = done
        ends += done
        if embedding:  # a plain loop: numba's row assignment checks for overlap, far slower
            p = episode[i, POINTER]
            for c in range(goal_obs.shape[1]):
                goal_obs[i, c] = checkpoint_emb[p, c]
        solved = episode[i, SOLVED]
        counts[MAZES_SOLVED, i] = solved if done else 0
        counts[MAX_CHECKPOINT, i] = episode[i, LAST_PAID] if done else -1
        scores[MEAN_STEPS, i] = episode[i, SOLVED_STEPS] / solved if done and solved > 0 else np.nan
        counts[INFO_MAZE, i], counts[INFO_CHECKPOINT, i] = episode[i, MAZE], episode[i, LAST_PAID]
        counts[INFO_MAZE_STEPS, i] = 0 if loaded else state[i, STEP_COUNT]  # a loaded maze starts at step 0
    return k, fresh, ends


@depends_on(_settle, _load_mazes)
@numba.njit(cache=True)
def _finish(
    table, rows, store, scores, counts, endings, goal_obs, grid,
    grids, state, door_pos, episode, flags, visit, miss_keys, miss_frames, loads, tabulated, start, start_obs,
    maze_doors, first_checkpoint, checkpoint_emb, num_mazes, tau2, time_limit, goal_pay, embedding,
):  # fmt: skip
    """`_settle`, the maze loads it asks for (after `_visit` read the old mazes' frames), and the
    observation into `grid`; returns `_settle`'s three numbers. The arguments are `_step`'s."""
    k, fresh, ends = _settle(
        episode, flags, state, visit, table, rows, store, checkpoint_emb, first_checkpoint, num_mazes, tau2,
        time_limit, goal_pay, embedding, scores, counts, endings, loads, goal_obs, tabulated,
    )  # fmt: skip
    if k:  # maze hand-overs and restarts
        _load_mazes(grids[CELLS], grids[OBS], state, door_pos, loads[0, :k], loads[1, :k], start_obs, start, maze_doors)
    src, dst = grids[OBS].reshape(-1), grid.reshape(-1)  # a flat loop: numba's array assignment is slower
    for q in range(dst.shape[0]):
        dst[q] = src[q]
    return k, fresh, ends


@depends_on(_step_mazes, _visit, _finish)
@numba.njit(cache=True)
def _step(
    actions, table, rows, store, scores, counts, endings, goal_obs, grid,
    grids, state, door_pos, episode, flags, visit, miss_keys, miss_frames, loads, tabulated, start, start_obs,
    maze_doors, first_checkpoint, checkpoint_emb, num_mazes, tau2, time_limit, goal_pay, embedding,
):  # fmt: skip
    """One step of every env. The first nine arguments change from step to step (the cache's arrays
    when it grows); the rest are `MazeSequenceEnv._kernel_args`.

    Returns (the index of the first unknown action, or -1: then nothing moved; how many states
    `_visit` queued for the encoder: then Python encodes them and calls `_finish`; else `_finish`'s
    three numbers).
    """
    # Envs restarting their episode stand still. `_step_mazes` sets the ended flags in its `ended`
    # argument: a copy, so that flags[RESTART] stays the mask.
    ended = flags[RESTART].copy()
    # minigrid's reward goes to the reward row, which `_settle` then fills with the task's.
    bad, _ = _step_mazes(grids, state, door_pos, actions, ended, NO_TRUNCATION, scores[REWARD], flags[:2])
    if bad >= 0:
        return bad, 0, 0, 0, 0
    if embedding:
        misses = _visit(episode, flags, num_mazes, start, start_obs, grids, state, table, visit, miss_keys, miss_frames)
        if misses:
            return -1, misses, 0, 0, 0
    k, fresh, ends = _finish(
        table, rows, store, scores, counts, endings, goal_obs, grid,
        grids, state, door_pos, episode, flags, visit, miss_keys, miss_frames, loads, tabulated, start, start_obs,
        maze_doors, first_checkpoint, checkpoint_emb, num_mazes, tau2, time_limit, goal_pay, embedding,
    )  # fmt: skip
    return -1, 0, k, fresh, ends


def start_room_states(seq: MazeSequence, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(keys int64[S], frames uint8[S, W, W, 3]) of every state of maze m with its doors closed.

    The cells the agent can walk to from its start with every door shut (floor
    and the goal: minigrid's forward rule, closed doors blocking), in all four
    directions; each frame is what the env shows there (the start frame, its
    agent moved).
    """
    floor = seq.start_obs[m].copy()
    (sx, sy), w = seq.start_pos[m], seq.size
    floor[sx, sy] = (OBJ_EMPTY, 0, 0)
    walkable = (floor[..., 0] == OBJ_EMPTY) | (floor[..., 0] == OBJ_GOAL)
    seen, todo = {(int(sx), int(sy))}, [(int(sx), int(sy))]
    while todo:  # flood fill, a room has at most W² cells
        x, y = todo.pop()
        for dx, dy in DIR_TO_VEC.tolist():
            nxt = (x + dx, y + dy)
            if 0 <= nxt[0] < w and 0 <= nxt[1] < w and walkable[nxt] and nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    cells = np.repeat(np.array(sorted(seen), dtype=np.int64), 4, axis=0)
    direction = np.tile(np.arange(4, dtype=np.int64), len(seen))
    frames = np.repeat(floor[None], len(cells), axis=0)
    frames[np.arange(len(cells)), cells[:, 0], cells[:, 1]] = np.stack(
        [np.full(len(cells), OBJ_AGENT), np.full(len(cells), COLOR_RED), direction], axis=1
    )
    keys = state_keys(np.full(len(cells), m), np.zeros(len(cells), np.int64), cells, direction, w)
    return keys, frames


@dataclass(frozen=True)
class MazeSequence:
    """A demos dataset as the task needs it: each maze's start state, and the checkpoints."""

    size: int
    start_obs: np.ndarray  # uint8[K, W, W, 3]: frame t = 0 of each maze
    start_pos: np.ndarray  # int64[K, 2]
    start_dir: np.ndarray  # int64[K]
    door_pos: np.ndarray  # int64[K, MAX_DOORS, 2]: doors in a fixed order (bit k of a door mask)
    num_doors: np.ndarray  # int64[K]
    checkpoint_frame: np.ndarray  # int64[C]: index in the video of checkpoint k
    checkpoint_maze: np.ndarray  # int64[C]
    checkpoint_obs: np.ndarray  # uint8[C, W, W, 3]
    checkpoint_key: np.ndarray  # int64[C]: the checkpoint's state (cache.state_keys)
    first_checkpoint: np.ndarray  # int64[K + 1]: first checkpoint in maze m or later (C past the end)
    expert_actions: np.ndarray  # int8[F − K]: the expert's actions, in video order

    @property
    def num_mazes(self) -> int:
        return len(self.start_obs)

    @property
    def num_checkpoints(self) -> int:
        return len(self.checkpoint_frame)

    @classmethod
    def from_demos(cls, demos_dir: str | Path, grid_size: int, checkpoint_every: int) -> MazeSequence:
        """Read `data/demos/<dataset>/`; ValueError naming the problem if it does not fit."""
        demos_dir = Path(demos_dir)
        if not demos_dir.is_dir():
            raise MissingFileError(f"{demos_dir}: no demos dataset there (run the demos stage first)")
        frames = read_frames(demos_dir / "frames.parquet")
        mazes = read_mazes(demos_dir / "mazes.parquet")
        return cls.from_frames(frames, mazes, grid_size, checkpoint_every, str(demos_dir))

    @classmethod
    def from_frames(cls, frames: Frames, mazes, grid_size: int, checkpoint_every: int, where: str) -> MazeSequence:
        """The task of a video in memory (`mazes`: its mazes.parquet rows, maze_id 0..K-1); `where`
        names it in errors."""
        if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, np.integer)):
            raise ValueError(f"checkpoint_every = {checkpoint_every!r}: must be an integer >= 1")
        if checkpoint_every < 1:
            raise ValueError(f"checkpoint_every = {checkpoint_every}: must be >= 1")
        if frames.grid_size != grid_size or (mazes.grid_size != grid_size).any():
            raise BadFileError(
                f"{where}: the demos are {frames.grid_size}x{frames.grid_size} mazes, but grid_size = {grid_size}"
            )
        if len(frames) == 0 or not np.array_equal(mazes.maze_id.to_numpy(), np.arange(len(mazes))):
            raise BadFileError(f"{where}: mazes.parquet must list mazes 0..K-1 in order, with frames")
        first = mazes.first_frame.to_numpy().astype(np.int64)
        start_obs = frames.obs[first]
        k = len(first)
        start_pos = mazes[["start_x", "start_y"]].to_numpy().astype(np.int64)
        start_dir = mazes.start_dir.to_numpy().astype(np.int64)
        agent = start_obs[np.arange(k), start_pos[:, 0], start_pos[:, 1]]
        if not ((agent[:, 0] == OBJ_AGENT) & (agent[:, 2] == start_dir)).all():
            raise BadFileError(f"{where}: mazes.parquet start states do not match the first frames")
        door_pos = np.zeros((k, MAX_DOORS, 2), dtype=np.int64)
        num_doors = np.zeros(k, dtype=np.int64)
        for m in range(k):
            doors = np.argwhere(start_obs[m, :, :, 0] == OBJ_DOOR)
            door_pos[m, : len(doors)] = doors
            num_doors[m] = len(doors)
        ckpt = np.arange(checkpoint_every, len(frames), checkpoint_every, dtype=np.int64)
        ckpt_maze = frames.maze_id[ckpt].astype(np.int64)
        ckpt_obs = frames.obs[ckpt]
        # Each checkpoint's state, as the cache keys it: agent cell and direction,
        # doors open where the frame shows an open door or the agent standing in one.
        x, y, direction, mask = read_pose(ckpt_obs, door_pos[ckpt_maze], num_doors[ckpt_maze])
        ckpt_key = state_keys(ckpt_maze, mask, np.stack([x, y], axis=1), direction, grid_size)
        return cls(
            size=grid_size,
            start_obs=start_obs,
            start_pos=start_pos,
            start_dir=start_dir,
            door_pos=door_pos,
            num_doors=num_doors,
            checkpoint_frame=ckpt,
            checkpoint_maze=ckpt_maze,
            checkpoint_obs=ckpt_obs,
            checkpoint_key=ckpt_key,
            first_checkpoint=np.searchsorted(ckpt_maze, np.arange(k + 1)).astype(np.int64),
            expert_actions=frames.action[frames.action >= 0].copy(),
        )


class MazeSequenceEnv(VectorEnv):
    """`num_envs` agents, each playing the whole sequence; gymnasium VectorEnv, NEXT_STEP autoreset.

    The task has no randomness (the mazes are the dataset's): `reset(seed=)` is
    accepted and changes nothing.
    """

    def __init__(
        self,
        sequence: MazeSequence,
        num_envs: int = 1,
        reward: str = "embedding",
        encoder: Encoder | None = None,
        tau: float = 1e-6,
        time_limit: int = 100,
        goal_reward: float = 0.0,
        embed_batch: int = 4096,
    ):
        if reward not in REWARDS:
            raise ValueError(f"reward = {reward!r}: must be one of {list(REWARDS)}")
        if reward == "embedding" and encoder is None:
            raise ValueError("reward = 'embedding' needs an encoder (frames uint8[N, W, W, 3] -> float32[N, d])")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be a positive integer")
        if not tau >= 0:
            raise ValueError(f"tau = {tau}: must be >= 0")
        if not isinstance(time_limit, int) or time_limit < 1:
            raise ValueError(f"time_limit = {time_limit!r}: must be an integer >= 1")
        self.seq, self.reward_kind, self._embedding = sequence, reward, reward == "embedding"
        self.tau, self.time_limit, self.goal_reward = float(tau), time_limit, float(goal_reward)
        n, w = num_envs, sequence.size
        self.num_envs = n
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        self.batch = MazeBatch(n, w, NO_TRUNCATION)

        grid = spaces.Box(0, 255, (w, w, 3), dtype=np.uint8)
        if self._embedding:
            self.checkpoint_emb = self._embed_checkpoints(encoder, embed_batch)
            self.dim = self.checkpoint_emb.shape[1]
            # One extra row of zeros: the "goal" once every checkpoint is behind.
            self.checkpoint_emb = np.vstack([self.checkpoint_emb, np.zeros((1, self.dim), np.float32)])
            # The cache starts with the checkpoints' own states, so that the agent
            # standing in a checkpoint's state gets bit for bit the checkpoint's
            # embedding: an encoder run on another batch may differ in the last
            # float bits (BLAS blocking), more than the paper's tau = 1e-6.
            self.cache = EmbeddingCache(encoder, self.dim)
            self.cache.add(sequence.checkpoint_key, self.checkpoint_emb[:-1])
            goal = spaces.Box(-np.inf, np.inf, (self.dim,), dtype=np.float32)
            self.single_observation_space = spaces.Dict({"grid": grid, "goal": goal})
        else:
            self.single_observation_space = spaces.Dict({"grid": grid})
            # The kernels take arrays of the right types either way.
            self.checkpoint_emb = np.zeros((1, 1), np.float32)
            self.cache = EmbeddingCache(lambda f: np.zeros((len(f), 1), np.float32), 1, capacity=2)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)

        #: Per env: maze, pointer (next checkpoint to reach), last checkpoint paid, idle steps
        #: (since the last progress), mazes solved and their steps; the attributes below are views.
        self.episode = np.zeros((n, 6), dtype=np.int64)
        self.maze, self.pointer, self.last_paid = (self.episode[:, c] for c in (MAZE, POINTER, LAST_PAID))
        self.idle, self.solved, self.solved_steps = (self.episode[:, c] for c in (IDLE, SOLVED, SOLVED_STEPS))
        self._flags = np.zeros((3, n), dtype=np.bool_)  # rows GOAL, MINIGRID_TRUNCATED, RESTART
        self._autoreset = self._flags[RESTART]
        self._num_ended = 0  # episodes that ended on the last step
        self._all = np.ones(n, dtype=np.bool_)
        self._all.flags.writeable = False  # the infos' "every env" mask: shared, so read-only
        # Each maze's start state as `MazeBatch.load` takes it (x, y, direction, number of doors), and
        # as the cache keys it (column START_KEY).
        k = sequence.num_mazes
        start_key = state_keys(np.arange(k), np.zeros(k, np.int64), sequence.start_pos, sequence.start_dir, w)
        self._start = np.column_stack([sequence.start_pos, sequence.start_dir, sequence.num_doors, start_key])
        # Per-step scratch of the kernels.
        self._visit = np.empty((n, 3), dtype=np.int64)
        self._miss_keys = np.empty(5 * n, dtype=np.int64)
        self._miss_frames = np.empty((5 * n, w, w, 3), dtype=np.uint8)
        self._loads = np.empty((2, n), dtype=np.int64)  # envs to load, their mazes
        self._no_goal = np.empty((n, 1), np.float32)
        # Start rooms encoded (`_tabulate`); for sparse there is nothing to encode.
        self._tabulated = np.full(sequence.num_mazes, not self._embedding, dtype=np.bool_)
        self._tau2 = self.tau * self.tau
        self._goal_pay = 1.0 if reward == "sparse" else self.goal_reward
        self._grid_shape, self._goal_shape = (n, w, w, 3), (n, self.checkpoint_emb.shape[1])  # the step's outputs
        #: `_step`'s arguments after the per-step ones: arrays updated in place, tables, scalars.
        b = self.batch
        self._kernel_args = (
            b.grids, b.state, b.door_pos, self.episode, self._flags, self._visit, self._miss_keys, self._miss_frames,
            self._loads, self._tabulated, self._start, sequence.start_obs, sequence.door_pos, sequence.first_checkpoint,
            self.checkpoint_emb, sequence.num_mazes, self._tau2, self.time_limit, self._goal_pay, self._embedding,
        )  # fmt: skip

    def _embed_checkpoints(self, encoder: Encoder, embed_batch: int) -> np.ndarray:
        obs = self.seq.checkpoint_obs
        if len(obs) == 0:
            raise ValueError("the video is shorter than checkpoint_every: no checkpoint to reward")
        parts = [check_embeddings(encoder(obs[:1]), 1, "a checkpoint frame")]
        dim = parts[0].shape[1]
        for s in range(1, len(obs), embed_batch):
            chunk = obs[s : s + embed_batch]
            parts.append(check_embeddings(encoder(chunk), len(chunk), "checkpoint frames", dim))
        return np.concatenate(parts)

    # ------------------------------------------------------------ state

    def _tabulate(self, mazes: np.ndarray) -> None:
        """Encode the start rooms of the mazes not tabulated yet (`start_room_states`), in a few calls."""
        todo = mazes[~self._tabulated[mazes]]
        for m in np.unique(todo).tolist():
            self._tabulated[m] = True
            keys, frames = start_room_states(self.seq, m)
            new = self.cache.missing(keys)
            keys, frames = keys[new], frames[new]
            for s in range(0, len(keys), TABLE_BATCH):
                self.cache.insert_new(keys[s : s + TABLE_BATCH], frames[s : s + TABLE_BATCH])

    def _infos(self, counts: np.ndarray | None = None, scores=None, endings=None) -> dict[str, Any]:
        """The step's info dict from `_settle`'s outputs (None: after a reset, from the state)."""
        every = self._all
        if counts is None:
            maze, checkpoint, steps = self.maze.copy(), self.last_paid.copy(), self.batch.step_count.copy()
        else:
            maze, checkpoint, steps = counts[INFO_MAZE], counts[INFO_CHECKPOINT], counts[INFO_MAZE_STEPS]
        info = {"maze": maze, "_maze": every, "checkpoint": checkpoint, "_checkpoint": every}
        info["maze_steps"], info["_maze_steps"] = steps, every
        if endings is not None and self._num_ended:
            done = endings[OUT_ENDED]
            info["mazes_solved"], info["_mazes_solved"] = counts[MAZES_SOLVED], done
            info["max_checkpoint"], info["_max_checkpoint"] = counts[MAX_CHECKPOINT], done
            info["mean_steps_per_maze"], info["_mean_steps_per_maze"] = scores[MEAN_STEPS], done
        return info

    def get_state(self) -> dict[str, np.ndarray]:
        """Every env's place in its episode (mazes, agents, doors, pointers, counters), copied: with
        `set_state`, a resumed run steps on as the run it continues (the embedding cache only saves time)."""
        b = self.batch
        return {"grids": b.grids.copy(), "state": b.state.copy(), "door_pos": b.door_pos.copy(),
                "episode": self.episode.copy(), "flags": self._flags.copy(),
                "num_ended": np.array(self._num_ended)}  # fmt: skip

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        b = self.batch
        for target, key in ((b.grids, "grids"), (b.state, "state"), (b.door_pos, "door_pos"),
                            (self.episode, "episode"), (self._flags, "flags")):  # fmt: skip
            if state[key].shape != target.shape:
                raise ValueError(f"env state {key!r}: shape {state[key].shape}, expected {target.shape}")
            target[...] = state[key]  # in place: the kernels hold these arrays
        self._num_ended = int(state["num_ended"])

    # ------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        mask = self._all
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
        envs = np.flatnonzero(mask)
        seq, first = self.seq, np.zeros(len(envs), dtype=np.int64)
        self.batch.load(envs, first, seq.start_obs, self._start, seq.door_pos)
        self._tabulate(np.zeros(1, dtype=np.int64))
        self.episode[envs] = 0
        self.last_paid[envs] = -1
        self._autoreset[envs] = False
        self._num_ended = int(self._autoreset.sum())
        obs = {"grid": self.batch.obs.copy()}
        if self._embedding:
            obs["goal"] = self.checkpoint_emb[self.pointer]
        return obs, self._infos()

    def step(self, actions):
        actions = as_actions(actions, self.num_envs)
        n, c, embedding = self.num_envs, self.cache, self._embedding
        # Fresh outputs (as SyncVectorEnv's), packed: rewards, terminations, infos are rows of these.
        scores, counts, endings = np.empty((2, n)), np.empty((5, n), np.int64), np.empty((3, n), np.bool_)
        grid = np.empty(self._grid_shape, np.uint8)
        goal = np.empty(self._goal_shape, np.float32) if embedding else self._no_goal
        bad, misses, loads, fresh, self._num_ended = _step(
            actions, c.keys, c.rows, c.store, scores, counts, endings, goal, grid, *self._kernel_args
        )
        if bad >= 0:
            raise unknown_action(actions, bad)
        if misses:  # one encoder call per step at most, only for states never seen (and their twins)
            c.insert_new(self._miss_keys[:misses].copy(), self._miss_frames[:misses])  # may grow c's arrays
            loads, fresh, self._num_ended = _finish(
                c.keys, c.rows, c.store, scores, counts, endings, goal, grid, *self._kernel_args
            )
        if fresh:
            self._tabulate(self._loads[1, :loads])
        obs = {"grid": grid, "goal": goal} if embedding else {"grid": grid}
        infos = self._infos(counts, scores, endings)
        return obs, scores[REWARD], endings[OUT_TERMINATED], endings[OUT_TRUNCATED], infos
