"""The maze-sequence task's data: a demos dataset as the task plays it (the paper's "one long video").

Frame (k + 1)·`checkpoint_every` of the flattened expert video is checkpoint k, k = 0 … C − 1 (with
`goal_checkpoints`, each maze's last frame too, the agent on its goal: then the goal the agent heads
for after a maze's last checkpoint is that maze's goal, not the next maze's first checkpoint); each
maze's start state is where the agent enters it. `start_room_states` lists the states the task
encodes at once when an agent first enters a maze (env.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.errors import BadFileError, MissingFileError
from stages.records import Frames, read_frames, read_mazes, select_mazes
from stages.task.cache import state_keys
from stages.world.maze import (
    DIR_TO_VEC,
    MAX_DOORS,
    OBJ_AGENT,
    OBJ_DOOR,
    OBJ_EMPTY,
    agent_poses,
    read_pose,
    walkable,
    with_agent,
)


def start_room_states(seq: MazeSequence, m: int, whole_room: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(keys int64[S], frames uint8[S, W, W, 3]) of every state of maze m with its doors closed (or,
    without `whole_room`, of the start cell alone).

    The cells the agent can walk to from its start with every door shut (floor
    and the goal: minigrid's forward rule, closed doors blocking), in all four
    directions; each frame is what the env shows there (the start frame, its
    agent moved).
    """
    floor = seq.start_obs[m].copy()
    (sx, sy), w = seq.start_pos[m], seq.size
    floor[sx, sy] = (OBJ_EMPTY, 0, 0)
    open_cells = walkable(floor)
    seen, todo = {(int(sx), int(sy))}, [(int(sx), int(sy))] if whole_room else []
    while todo:  # flood fill, a room has at most W² cells
        x, y = todo.pop()
        for dx, dy in DIR_TO_VEC.tolist():
            nxt = (x + dx, y + dy)
            if 0 <= nxt[0] < w and 0 <= nxt[1] < w and open_cells[nxt] and nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    cells = np.array(sorted(seen), dtype=np.int64)
    frames = with_agent(floor, cells)
    cells, direction = agent_poses(cells)  # the frames' order
    keys = state_keys(np.full(len(cells), m), np.zeros(len(cells), np.int64), cells, direction, w)
    return keys, frames


#: Consecutive-frame pairs a sequence keeps for the embedding's step scale.
CONSECUTIVE_SAMPLE = 256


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
    #: uint8[S, 2, W, W, 3]: frames t − 1 and t of one maze at up to CONSECUTIVE_SAMPLE checkpoints, evenly
    #: spread: the embedding's step scale (`MazeSequenceEnv.step_distance`)
    consecutive_obs: np.ndarray

    @property
    def num_mazes(self) -> int:
        return len(self.start_obs)

    @property
    def num_checkpoints(self) -> int:
        return len(self.checkpoint_frame)

    @classmethod
    def from_demos(
        cls, demos_dir: str | Path, grid_size: int, checkpoint_every: int, mazes: int | None = None,
        goal_checkpoints: bool = False,
    ) -> MazeSequence:  # fmt: skip
        """Read `data/demos/<dataset>/` (its first `mazes` mazes alone, if given); ValueError naming the
        problem if it does not fit."""
        demos_dir = Path(demos_dir)
        if not demos_dir.is_dir():
            raise MissingFileError(f"{demos_dir}: no demos dataset there (run the demos stage first)")
        frames = read_frames(demos_dir / "frames.parquet")
        rows = read_mazes(demos_dir / "mazes.parquet")
        if mazes is not None:
            frames, rows = select_mazes(frames, rows, np.arange(min(mazes, len(rows))))
        return cls.from_frames(frames, rows, grid_size, checkpoint_every, str(demos_dir), goal_checkpoints)

    @classmethod
    def from_frames(
        cls, frames: Frames, mazes, grid_size: int, checkpoint_every: int, where: str, goal_checkpoints: bool = False
    ) -> MazeSequence:
        """The task of a video in memory (`mazes`: its mazes.parquet rows, maze_id 0..K-1); `where`
        names it in errors; `goal_checkpoints`: each maze's last frame is a checkpoint too."""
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
        if goal_checkpoints:  # a maze's last frame: the one before the next maze's first (the video's last)
            ckpt = np.union1d(ckpt, np.append(first[1:] - 1, len(frames) - 1)).astype(np.int64)
        ckpt_maze = frames.maze_id[ckpt].astype(np.int64)
        ckpt_obs = frames.obs[ckpt]
        # Each checkpoint's state, as the cache keys it: agent cell and direction,
        # doors open where the frame shows an open door or the agent standing in one.
        x, y, direction, mask = read_pose(ckpt_obs, door_pos[ckpt_maze], num_doors[ckpt_maze])
        ckpt_key = state_keys(ckpt_maze, mask, np.stack([x, y], axis=1), direction, grid_size)
        # Frames before a checkpoint in the same maze (a maze's first frame follows another maze's).
        sample = ckpt[np.unique(np.linspace(0, len(ckpt) - 1, min(len(ckpt), CONSECUTIVE_SAMPLE)).astype(np.int64))]
        sample = sample[frames.maze_id[sample - 1] == frames.maze_id[sample]]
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
            consecutive_obs=np.stack([frames.obs[sample - 1], frames.obs[sample]], axis=1),
        )
