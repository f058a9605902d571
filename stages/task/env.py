"""The maze-sequence task as a gymnasium VectorEnv: the paper's "one long video", played by the agent.

An episode begins at maze 0 of the sequence (`task.start: first`, the paper), at a maze drawn
per episode (`random`), or at one drawn from maze 0 to the furthest the env has entered so far
(`frontier`); reaching a maze's goal loads the next maze, in video order; the episode ends
(terminated) after the last maze's goal.

Rewards (`reward=`):
    sparse     +1 per maze goal reached, nothing else (the paper's pure-RL baseline)
    embedding  +1 when ‖φ(s) − φ(checkpoint)‖₂ < τ for a state s the agent visits and one of the next
               `task.window` checkpoints (1: the next one, the paper's rule); the pointer then moves
               past it, so no checkpoint pays twice. Plus `goal_reward` per maze goal, and with
               `task.shaping` > 0 the potential-based term shaping·(γΦ(s′) − Φ(s)), Φ(s) = −‖φ(s) −
               φ(next checkpoint)‖ (Ng et al. 1999: the optimal policy stays the same).
    φ is the encoder's embedding, or with `task.embedding_norm: unit` the embedding mean-centred
    (on the checkpoints' mean) and L2-normalised; `task.tau_fraction` sets τ from the encoder's own
    median distance between consecutive frames (`MazeSequenceEnv.step_distance`), `task.shaping_per_step`
    the shaping coefficient (per that distance).

States the agent visits: the state after each action and, on a goal, the next maze's start state
too (in the video the goal frame is followed by the next maze's first frame, and either may be a
checkpoint); the agent's observation after a goal is that start state. So the expert's own actions
visit every frame of the video and collect every checkpoint. Checkpoints of a maze the agent has
left can never be reached again: on entering maze m the pointer skips to m's first checkpoint.

Time limit: the episode ends (truncated) when `time_limit` steps pass with no progress: no
checkpoint paid and no goal reached (for sparse: no goal reached).

Observation: Dict(grid = uint8[W, W, 3] minigrid full-grid encoding, goal = float32[d] the next
checkpoint's φ, zeros once none is left; with `task.observe_state` also state = float32[d], the
agent's own φ(s); with `task.goal_frame` also goal_frame = uint8[W, W, 3], the next checkpoint's
frame of the video, zeros once none is left); `sparse` has `grid` only; with `task.observe_action`
(either reward) also action = float32[A], the policy's previous action one-hot, zeros on a maze's first
step (a memoryless policy's most likely actions can undo each other, left then right, for ever).
φ runs once per distinct state (`cache.py`), in few calls: the first time an agent enters a maze, every
state of its start room is encoded at once (`sequence.start_room_states`, in batches of `TABLE_BATCH`);
later a new state is encoded with its three turned twins. An encoder call has a fixed cost several times
that of a frame, and a learning agent starts near random, visiting most of its start room in its first
few hundred steps (README, Speed). The step itself is `rule.step`, one numba call.

info (gymnasium vector style, a `_key` mask beside each key):
    every step   maze (index in the sequence), checkpoint (last checkpoint paid, −1 none),
                 maze_steps (steps in the current maze)
    episode end  mazes_solved, max_checkpoint, checkpoints_paid (in the episode),
                 mean_steps_per_maze (over solved mazes; NaN if none)
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from stages.params import TaskParams
from stages.task import rule
from stages.task.cache import EMPTY, EmbeddingCache, Encoder, check_embeddings, state_keys
from stages.task.rule import (
    CHECKPOINTS_PAID,
    IDLE,
    INFO_CHECKPOINT,
    INFO_MAZE,
    INFO_MAZE_STEPS,
    LAST_PAID,
    MAX_CHECKPOINT,
    MAZE,
    MAZES_SOLVED,
    MEAN_STEPS,
    NO_TRUNCATION,
    OUT_ENDED,
    OUT_TERMINATED,
    OUT_TRUNCATED,
    POINTER,
    RESTART,
    REWARD,
    SOLVED,
    SOLVED_STEPS,
    Rule,
)  # fmt: skip
from stages.task.sequence import MazeSequence, start_room_states
from stages.world.batched import (
    ACTION_SETS,
    AGENT_DIR,
    AGENT_X,
    AGENT_Y,
    NUM_ACTIONS,
    OPEN_DOORS,
    MazeBatch,
    as_actions,
    unknown_action,
)

REWARDS = ("sparse", "embedding")
#: Frames per encoder call when a start room is tabulated: from about this many on a frame costs
#: the least; far larger batches outgrow the CPU caches (README, Speed).
TABLE_BATCH = 64


def unit_rows(emb: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Rows of `emb` less `centre`, L2-normalised (a row equal to the centre stays zero)."""
    x = (emb - centre).astype(np.float32)
    norm = np.sqrt((x * x).sum(axis=1, keepdims=True))
    return x / np.where(norm > 0, norm, 1)


def unit_encoder(encoder: Encoder, centre: np.ndarray) -> Encoder:
    """`encoder`'s embeddings less `centre`, L2-normalised (`task.embedding_norm: unit`)."""
    return lambda frames: unit_rows(check_embeddings(encoder(frames), len(frames), "frames"), centre)


class MazeSequenceEnv(VectorEnv):
    """`num_envs` agents, each playing the sequence; gymnasium VectorEnv, NEXT_STEP autoreset.

    The one random choice is where an episode begins under `task.start: random` or `frontier`: a hash
    of (`reset(seed=)`, env, episode count), `rule.start_maze`, so a run's draws follow from its seed.
    `gamma` is the agent's discount, for the shaping term.
    """

    def __init__(
        self,
        sequence: MazeSequence,
        num_envs: int = 1,
        reward: str = "embedding",
        encoder: Encoder | None = None,
        task: TaskParams | None = None,
        gamma: float = 0.99,
    ):
        task = TaskParams() if task is None else task
        if reward not in REWARDS:
            raise ValueError(f"reward = {reward!r}: must be one of {list(REWARDS)}")
        if reward == "embedding" and encoder is None:
            raise ValueError("reward = 'embedding' needs an encoder (frames uint8[N, W, W, 3] -> float32[N, d])")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be a positive integer")
        wants_shaping = task.shaping > 0 or task.shaping_per_step is not None
        if reward == "sparse" and (wants_shaping or task.observe_state or task.goal_frame):
            raise ValueError(
                "task.shaping, task.shaping_per_step, task.observe_state and task.goal_frame need checkpoints: "
                "not with the sparse reward"
            )
        self.seq, self.reward_kind, self._embedding, self.task = sequence, reward, reward == "embedding", task
        self.gamma = float(gamma)
        n, w = num_envs, sequence.size
        self.num_envs = n
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        self.batch = MazeBatch(n, w, NO_TRUNCATION)

        #: τ and the shaping coefficient as used (`tau_fraction`, `shaping_per_step` scale them to the encoder)
        self.tau, self.shaping = task.tau, task.shaping
        grid = spaces.Box(0, 255, (w, w, 3), dtype=np.uint8)
        #: the world's action of each of the policy's (`task.actions`); None: the identity, all seven
        self.action_set = None if task.actions == "all" else np.array(ACTION_SETS[task.actions], np.int64)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS if self.action_set is None else len(self.action_set))
        seen_action = {"action": spaces.Box(0.0, 1.0, (self.single_action_space.n,), np.float32)}
        seen_action = seen_action if task.observe_action else {}
        if self._embedding:
            checkpoint_emb = self._embed_checkpoints(encoder, task.embed_batch)
            if task.embedding_norm == "unit":
                centre = checkpoint_emb.mean(axis=0)
                checkpoint_emb = unit_rows(checkpoint_emb, centre)
                encoder = unit_encoder(encoder, centre)
            self.encoder, self.dim = encoder, checkpoint_emb.shape[1]
            if task.tau_fraction is not None:
                self.tau = task.tau_fraction * self._scale("task.tau_fraction")
            if task.shaping_per_step is not None:
                self.shaping = task.shaping_per_step / self._scale("task.shaping_per_step")
            # One extra row of zeros: the "goal" once every checkpoint is behind.
            self.checkpoint_emb = np.vstack([checkpoint_emb, np.zeros((1, self.dim), np.float32)])
            # The cache starts with the checkpoints' own states, so that the agent
            # standing in a checkpoint's state gets bit for bit the checkpoint's
            # embedding: an encoder run on another batch may differ in the last
            # float bits (BLAS blocking), more than the paper's tau = 1e-6.
            self.cache = EmbeddingCache(encoder, self.dim)
            self.cache.add(sequence.checkpoint_key, checkpoint_emb)
            embedding_space = spaces.Box(-np.inf, np.inf, (self.dim,), dtype=np.float32)
            observed = {"grid": grid, "goal": embedding_space}
            if task.observe_state:
                observed["state"] = embedding_space
            if task.goal_frame:
                observed["goal_frame"] = grid
                self.checkpoint_frames = np.concatenate([sequence.checkpoint_obs, np.zeros((1, w, w, 3), np.uint8)])
            self.single_observation_space = spaces.Dict({**observed, **seen_action})
        else:
            self.encoder, self.single_observation_space = None, spaces.Dict({"grid": grid, **seen_action})
            # The kernels take arrays of the right types either way.
            self.checkpoint_emb = np.zeros((1, 1), np.float32)
            self.cache = EmbeddingCache(lambda f: np.zeros((len(f), 1), np.float32), 1, capacity=2)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)

        #: Per env, the columns `rule.MAZE` … `rule.PAID`; the attributes below are views.
        self.episode = np.zeros((n, rule.EPISODE_COLUMNS), dtype=np.int64)
        self.maze, self.pointer, self.last_paid = (self.episode[:, c] for c in (MAZE, POINTER, LAST_PAID))
        self.idle, self.solved, self.solved_steps = (self.episode[:, c] for c in (IDLE, SOLVED, SOLVED_STEPS))
        self._flags = np.zeros((3, n), dtype=np.bool_)  # rows GOAL, MINIGRID_TRUNCATED, RESTART
        self._autoreset = self._flags[RESTART]
        self._num_ended = 0  # episodes that ended on the last step
        self._potential = np.zeros(n)  # shaping's Φ of each env's current state
        self._last_action = np.full(n, -1, np.int64)  # the policy's, −1 on a maze's first step (observe_action)
        # What the step reads of `task` beyond the kernels' rule (plain attributes: a step is ~16 µs).
        self._goal_frame, self._observe_action = task.goal_frame, task.observe_action
        self._uses_state = self._embedding and (task.observe_state or self.shaping > 0)
        self._all = np.ones(n, dtype=np.bool_)
        self._all.flags.writeable = False  # the infos' "every env" mask: shared, so read-only
        # Each maze's start state as `MazeBatch.load` takes it (x, y, direction, number of doors), and
        # as the cache keys it (column rule.START_KEY).
        k = sequence.num_mazes
        start_key = state_keys(np.arange(k), np.zeros(k, np.int64), sequence.start_pos, sequence.start_dir, w)
        self._start = np.column_stack([sequence.start_pos, sequence.start_dir, sequence.num_doors, start_key])
        # Per-step scratch of the kernels.
        self._visits = np.empty((n, 3), dtype=np.int64)
        self._miss_keys = np.empty(5 * n, dtype=np.int64)
        self._miss_frames = np.empty((5 * n, w, w, 3), dtype=np.uint8)
        self._loads = np.empty((2, n), dtype=np.int64)  # envs to load, their mazes
        self._no_goal = np.empty((n, 1), np.float32)
        # Start rooms encoded (`_tabulate`); for sparse there is nothing to encode.
        self._tabulated = np.full(sequence.num_mazes, not self._embedding, dtype=np.bool_)
        self._grid_shape, self._goal_shape = (n, w, w, 3), (n, self.checkpoint_emb.shape[1])  # the step's outputs
        self._set_rule(seed=0)

    def _set_rule(self, seed: int) -> None:
        """The kernels' `Rule` (its seed: of the start draws) and `rule.step`'s arguments after the
        per-step ones: arrays updated in place, tables, the rule."""
        t, s, b = self.task, self.seq, self.batch
        goal_pay = 1.0 if self.reward_kind == "sparse" else t.goal_reward
        self._rule = Rule(
            self.tau * self.tau, t.window, t.time_limit, goal_pay, self._embedding, rule.STARTS.index(t.start), seed
        )
        self._kernel_args = (
            b.grids, b.state, b.door_pos, self.episode, self._flags, self._visits, self._miss_keys, self._miss_frames,
            self._loads, self._tabulated, self._start, s.start_obs, s.door_pos, s.first_checkpoint,
            self.checkpoint_emb, tuple(self._rule),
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

    @cached_property
    def step_distance(self) -> float:
        """The median ‖φ(frame) − φ(next frame)‖ over the sequence's consecutive-frame sample: the
        embedding's own scale, which `task.tau_fraction` and `task.shaping_per_step` are multiples of
        (NaN without a sample)."""
        pairs = self.seq.consecutive_obs
        if self.encoder is None or len(pairs) == 0:
            return float("nan")
        frames = pairs.reshape(-1, *pairs.shape[2:])
        emb = check_embeddings(self.encoder(frames), len(frames), "consecutive frames", self.dim)
        return float(np.median(np.linalg.norm(emb[0::2] - emb[1::2], axis=1)))

    def _scale(self, key: str) -> float:
        """`step_distance`, for the option `key` that is a multiple of it: an error where there is none."""
        if not self.step_distance > 0:  # NaN without a sample; 0 where consecutive frames embed alike
            raise ValueError(
                f"{key}: the step distance it scales by is {self.step_distance} (no consecutive frames, "
                "or an encoder that maps them to one point)"
            )
        return self.step_distance

    # ------------------------------------------------------------ state

    def _tabulate(self, mazes: np.ndarray) -> None:
        """Encode what an agent entering these mazes meets first, for those not tabulated yet: under
        `start: first` each start room (`start_room_states`, in a few calls: every agent of a run
        enters the same few mazes and roams their rooms), under `random` the start states with their
        turned twins, in one call (a maze is entered rarely there; the states it visits are encoded as
        it visits them, and a whole room would cost several times as many frames)."""
        todo = np.unique(mazes[~self._tabulated[mazes]])
        self._tabulated[todo] = True
        if self.task.start == "random" and len(todo):
            rooms = [start_room_states(self.seq, m, whole_room=False) for m in todo.tolist()]
            rooms = [(np.concatenate([k for k, _ in rooms]), np.concatenate([f for _, f in rooms]))]
        else:
            rooms = [start_room_states(self.seq, m) for m in todo.tolist()]
        for keys, frames in rooms:
            new = self.cache.missing(keys)
            keys, frames = keys[new], frames[new]
            for s in range(0, len(keys), TABLE_BATCH):
                self.cache.insert_new(keys[s : s + TABLE_BATCH], frames[s : s + TABLE_BATCH])

    def state_embeddings(self) -> np.ndarray:
        """float32[n, d]: φ of each env's current state, from the cache (which holds every state shown)."""
        s = self.batch.state
        pos = np.stack([s[:, AGENT_X], s[:, AGENT_Y]], axis=1)
        rows = self.cache.rows_of(state_keys(self.maze, s[:, OPEN_DOORS], pos, s[:, AGENT_DIR], self.seq.size))
        assert (rows != EMPTY).all(), "a state shown to the agent is missing from the embedding cache"
        return self.cache.store[rows]

    def _potentials(self, phi: np.ndarray) -> np.ndarray:
        """Shaping's Φ = −‖φ(s) − φ(next checkpoint)‖ per env (0 once no checkpoint is left)."""
        left = self.pointer < self.seq.num_checkpoints
        d = phi.astype(np.float64) - self.checkpoint_emb[self.pointer]
        return np.where(left, -np.sqrt((d * d).sum(axis=1)), 0.0)

    def _infos(self, counts: np.ndarray | None = None, scores=None, endings=None) -> dict[str, Any]:
        """The step's info dict from `rule.settle`'s outputs (None: after a reset, from the state)."""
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
            info["checkpoints_paid"], info["_checkpoints_paid"] = counts[CHECKPOINTS_PAID], done
            info["mean_steps_per_maze"], info["_mean_steps_per_maze"] = scores[MEAN_STEPS], done
        return info

    def get_state(self) -> dict[str, np.ndarray]:
        """Every env's place in its episode (mazes, agents, doors, pointers, counters), copied: with
        `set_state`, a resumed run steps on as the run it continues (the embedding cache only saves time)."""
        b = self.batch
        return {"grids": b.grids.copy(), "state": b.state.copy(), "door_pos": b.door_pos.copy(),
                "episode": self.episode.copy(), "flags": self._flags.copy(), "potential": self._potential.copy(),
                "num_ended": np.array(self._num_ended), "seed": np.array(self._rule.seed),
                "last_action": self._last_action.copy()}  # fmt: skip

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        b = self.batch
        arrays = {"grids": b.grids, "state": b.state, "door_pos": b.door_pos, "episode": self.episode,
                  "flags": self._flags, "potential": self._potential}  # fmt: skip
        for key, target in arrays.items():
            if key not in state or state[key].shape != target.shape:
                got = state[key].shape if key in state else "missing"
                raise ValueError(f"env state {key!r}: shape {got}, expected {target.shape}")
            target[...] = state[key]  # in place: the kernels hold these arrays
        self._num_ended = int(state["num_ended"])
        # A state saved before `observe_action` existed is of a run that never observed it.
        self._last_action[:] = state.get("last_action", -1)
        self._set_rule(int(state["seed"]))

    # ------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Begin a new episode in every env (or those of options["reset_mask"]); `seed` (an int, or
        SB3's list of one per env: its first) seeds the start draws from here on."""
        mask = self._all
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
        if isinstance(seed, list):
            seed = seed[0]
        if seed is not None:
            self._set_rule(int(seed))
        envs = np.flatnonzero(mask)
        mazes = rule.begin_episodes(self.episode, envs, tuple(self._rule), self.seq.first_checkpoint)
        self.batch.load(envs, mazes, self.seq.start_obs, self._start, self.seq.door_pos)
        self._tabulate(mazes)
        self._autoreset[envs] = False
        self._num_ended = int(self._autoreset.sum())
        obs = {"grid": self.batch.obs.copy()}
        if self._embedding:
            obs["goal"] = self.checkpoint_emb[self.pointer]
            if self.task.goal_frame:
                obs["goal_frame"] = self.checkpoint_frames[self.pointer]
            if self._uses_state:
                phi = self.state_embeddings()
                self._potential[envs] = self._potentials(phi)[envs]
                if self.task.observe_state:
                    obs["state"] = phi
        self._last_action[envs] = -1
        if self._observe_action:
            obs["action"] = self._action_one_hot()
        return obs, self._infos()

    def _action_one_hot(self) -> np.ndarray:
        out = np.zeros((self.num_envs, self.single_action_space.n), np.float32)
        has = np.flatnonzero(self._last_action >= 0)
        out[has, self._last_action[has]] = 1.0
        return out

    def world_actions(self, actions: np.ndarray) -> np.ndarray:
        """The world's actions (minigrid's numbers) of the policy's; ValueError on one outside its set."""
        if self.action_set is None:
            return actions
        bad = np.flatnonzero((actions < 0) | (actions >= len(self.action_set)))
        if len(bad):
            raise ValueError(f"Unknown action: {actions[bad[0]]} (task.actions {self.task.actions!r} has "
                             f"actions 0..{len(self.action_set) - 1})")  # fmt: skip
        return self.action_set[actions]

    def step(self, actions):
        chosen = as_actions(actions, self.num_envs)
        actions = self.world_actions(chosen)
        n, c, embedding = self.num_envs, self.cache, self._embedding
        restarted = self._autoreset.copy() if self.shaping else None
        # Fresh outputs (as SyncVectorEnv's), packed: rewards, terminations, infos are rows of these.
        scores, counts, endings = np.empty((2, n)), np.empty((6, n), np.int64), np.empty((3, n), np.bool_)
        grid = np.empty(self._grid_shape, np.uint8)
        goal = np.empty(self._goal_shape, np.float32) if embedding else self._no_goal
        bad, misses, loads, fresh, self._num_ended = rule.step(
            actions, c.keys, c.rows, c.store, scores, counts, endings, goal, grid, *self._kernel_args
        )
        if bad >= 0:
            raise unknown_action(actions, bad)
        if misses:  # one encoder call per step at most, only for states never seen (and their twins)
            c.insert_new(self._miss_keys[:misses].copy(), self._miss_frames[:misses])  # may grow c's arrays
            loads, fresh, self._num_ended = rule.finish(
                c.keys, c.rows, c.store, scores, counts, endings, goal, grid, *self._kernel_args
            )
        if fresh:
            self._tabulate(self._loads[1, :loads])
        obs = {"grid": grid, "goal": goal} if embedding else {"grid": grid}
        if self._uses_state:
            phi = self.state_embeddings()
            if self.shaping:
                potential = np.where(endings[OUT_TERMINATED], 0.0, self._potentials(phi))
                shaped = self.shaping * (self.gamma * potential - self._potential)
                scores[REWARD] += np.where(restarted, 0.0, shaped)  # a restart step pays nothing
                self._potential[:] = potential
            if self.task.observe_state:
                obs["state"] = phi
        if self._goal_frame:
            obs["goal_frame"] = self.checkpoint_frames[self.pointer]
        if self._observe_action:  # none on a maze's first step: after a goal, or a restart
            self._last_action[:] = np.where(counts[INFO_MAZE_STEPS] > 0, chosen, -1)
            obs["action"] = self._action_one_hot()
        infos = self._infos(counts, scores, endings)
        return obs, scores[REWARD], endings[OUT_TERMINATED], endings[OUT_TRUNCATED], infos
