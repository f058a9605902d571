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
`sparse` has `grid` only. φ runs once per distinct state (`cache.py`).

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

from stages.records import read_frames, read_mazes
from stages.task.cache import EmbeddingCache, Encoder, check_embeddings, state_keys
from stages.world.batched import NUM_ACTIONS, MazeBatch, check_actions
from stages.world.maze import DOOR_OPEN, MAX_DOORS, OBJ_AGENT, OBJ_DOOR

REWARDS = ("sparse", "embedding")
NO_TRUNCATION = 2**62  # the task's time limit replaces minigrid's max_steps


@numba.njit(cache=True)
def _pay(envs, rows, store, checkpoint_emb, pointer, last_paid, tau2, num_checkpoints, hit):
    """hit[j]: env envs[j]'s state is within tau of its next checkpoint; then move its pointer past it."""
    for j in range(envs.shape[0]):
        i = envs[j]
        p = pointer[i]
        hit[j] = False
        if p >= num_checkpoints:
            continue
        d2 = 0.0
        for k in range(store.shape[1]):
            diff = store[rows[j], k] - checkpoint_emb[p, k]
            d2 += diff * diff
        if d2 < tau2:
            hit[j] = True
            last_paid[i] = p
            pointer[i] = p + 1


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
        if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, np.integer)):
            raise ValueError(f"checkpoint_every = {checkpoint_every!r}: must be an integer >= 1")
        if checkpoint_every < 1:
            raise ValueError(f"checkpoint_every = {checkpoint_every}: must be >= 1")
        if not demos_dir.is_dir():
            raise FileNotFoundError(f"{demos_dir}: no demos dataset there (run the demos stage first)")
        frames = read_frames(demos_dir / "frames.parquet")
        mazes = read_mazes(demos_dir / "mazes.parquet")
        if frames.grid_size != grid_size or (mazes.grid_size != grid_size).any():
            raise ValueError(
                f"{demos_dir}: the demos are {frames.grid_size}x{frames.grid_size} mazes, but grid_size = {grid_size}"
            )
        if len(frames) == 0 or not np.array_equal(mazes.maze_id.to_numpy(), np.arange(len(mazes))):
            raise ValueError(f"{demos_dir}: mazes.parquet must list mazes 0..K-1 in order, with frames")
        first = mazes.first_frame.to_numpy().astype(np.int64)
        start_obs = frames.obs[first]
        k = len(first)
        start_pos = mazes[["start_x", "start_y"]].to_numpy().astype(np.int64)
        start_dir = mazes.start_dir.to_numpy().astype(np.int64)
        agent = start_obs[np.arange(k), start_pos[:, 0], start_pos[:, 1]]
        if not ((agent[:, 0] == OBJ_AGENT) & (agent[:, 2] == start_dir)).all():
            raise ValueError(f"{demos_dir}: mazes.parquet start states do not match the first frames")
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
        c = np.arange(len(ckpt))
        agent_xy = np.argwhere(ckpt_obs[..., 0] == OBJ_AGENT)[:, 1:]
        doors = door_pos[ckpt_maze]  # [C, MAX_DOORS, 2]
        cell = ckpt_obs[c[:, None], doors[..., 0], doors[..., 1]]  # [C, MAX_DOORS, 3]
        is_open = ((cell[..., 0] == OBJ_DOOR) & (cell[..., 2] == DOOR_OPEN)) | (cell[..., 0] == OBJ_AGENT)
        is_open &= np.arange(MAX_DOORS) < num_doors[ckpt_maze][:, None]
        mask = (is_open * (1 << np.arange(MAX_DOORS))).sum(axis=1)
        direction = ckpt_obs[c, agent_xy[:, 0], agent_xy[:, 1], 2].astype(np.int64)
        ckpt_key = state_keys(ckpt_maze, mask, agent_xy.astype(np.int64), direction, grid_size)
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
        self.seq, self.reward_kind = sequence, reward
        self.tau, self.time_limit, self.goal_reward = float(tau), time_limit, float(goal_reward)
        n, w = num_envs, sequence.size
        self.num_envs = n
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        self.batch = MazeBatch(n, w, NO_TRUNCATION)

        grid = spaces.Box(0, 255, (w, w, 3), dtype=np.uint8)
        if reward == "embedding":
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
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)

        self.maze = np.zeros(n, dtype=np.int64)
        self.pointer = np.zeros(n, dtype=np.int64)  # next checkpoint to reach
        self.last_paid = np.full(n, -1, dtype=np.int64)
        self.idle = np.zeros(n, dtype=np.int64)  # steps since the last progress
        self.solved = np.zeros(n, dtype=np.int64)
        self.solved_steps = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=np.bool_)
        self._all = np.ones(n, dtype=np.bool_)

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

    def _load_maze(self, envs: np.ndarray, maze: np.ndarray) -> None:
        s = self.seq
        for i, m in zip(envs.tolist(), maze.tolist()):
            self.batch.load(i, s.start_obs[m], s.start_pos[m], int(s.start_dir[m]), s.door_pos[m, : s.num_doors[m]])
        self.maze[envs] = maze

    def _start_episode(self, envs: np.ndarray) -> None:
        self._load_maze(envs, np.zeros(len(envs), dtype=np.int64))
        self.pointer[envs] = 0
        self.last_paid[envs] = -1
        self.idle[envs] = 0
        self.solved[envs] = 0
        self.solved_steps[envs] = 0
        self._autoreset[envs] = False

    def _pay_checkpoints(self, envs: np.ndarray) -> np.ndarray:
        """For the states envs are in now: bool[len(envs)], True where the next checkpoint is reached."""
        b = self.batch
        keys = state_keys(self.maze[envs], b.door_masks()[envs], b.pos[envs], b.direction[envs], b.size)
        rows = self.cache.rows_of(keys, b.obs[envs])
        hit = np.empty(len(envs), dtype=np.bool_)
        # numba: numpy's gathers of two [N, d] arrays per step cost more than the env step.
        _pay(
            envs, rows, self.cache.store, self.checkpoint_emb, self.pointer, self.last_paid,
            self.tau * self.tau, self.seq.num_checkpoints, hit,
        )  # fmt: skip
        return hit

    def _observation(self) -> dict[str, np.ndarray]:
        obs = {"grid": self.batch.obs.copy()}
        if self.reward_kind == "embedding":
            obs["goal"] = self.checkpoint_emb[self.pointer]
        return obs

    def _infos(self, done: np.ndarray) -> dict[str, Any]:
        every = self._all.copy()
        info = {
            "maze": self.maze.copy(),
            "_maze": every,
            "checkpoint": self.last_paid.copy(),
            "_checkpoint": every,
            "maze_steps": self.batch.step_count.copy(),
            "_maze_steps": every,
        }
        if done.any():
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = np.where(self.solved > 0, self.solved_steps / np.maximum(self.solved, 1), np.nan)
            info.update(
                mazes_solved=np.where(done, self.solved, 0),
                _mazes_solved=done.copy(),
                max_checkpoint=np.where(done, self.last_paid, -1),
                _max_checkpoint=done.copy(),
                mean_steps_per_maze=np.where(done, mean, np.nan),
                _mean_steps_per_maze=done.copy(),
            )
        return info

    # ------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        mask = self._all
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
        self._start_episode(np.flatnonzero(mask))
        return self._observation(), self._infos(np.zeros(self.num_envs, dtype=np.bool_))

    def step(self, actions):
        actions = check_actions(actions, self.num_envs)
        b, seq = self.batch, self.seq
        resetting = self._autoreset.copy()
        if resetting.any():
            self._start_episode(np.flatnonzero(resetting))
        active = ~resetting
        b.step(actions, active)
        reward = np.zeros(self.num_envs, dtype=np.float64)
        progress = np.zeros(self.num_envs, dtype=np.bool_)
        envs = np.flatnonzero(active)
        if self.reward_kind == "embedding":
            hit = self._pay_checkpoints(envs)
            reward[envs[hit]] += 1.0
            progress[envs[hit]] = True

        goal = np.flatnonzero(b.terminated)  # the agent stepped onto its maze's goal
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        if len(goal):
            reward[goal] += 1.0 if self.reward_kind == "sparse" else self.goal_reward
            progress[goal] = True
            self.solved[goal] += 1
            self.solved_steps[goal] += b.step_count[goal]
            last = self.maze[goal] == seq.num_mazes - 1
            terminated[goal[last]] = True
            nxt = goal[~last]
            if len(nxt):
                self._load_maze(nxt, self.maze[nxt] + 1)
                self.pointer[nxt] = np.maximum(self.pointer[nxt], seq.first_checkpoint[self.maze[nxt]])
                if self.reward_kind == "embedding":  # the next maze's start state is visited too
                    hit = self._pay_checkpoints(nxt)
                    reward[nxt[hit]] += 1.0

        self.idle[active] += 1
        self.idle[progress] = 0
        truncated = active & ~terminated & (self.idle >= self.time_limit)
        done = terminated | truncated
        self._autoreset = done
        return self._observation(), reward, terminated, truncated, self._infos(done)
