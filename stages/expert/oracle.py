"""A dynamics-aware reference ("oracle") for the temporal-distance task: no learning.

It answers "which bucket is the time difference of this frame pair in?" from
what the two frames show plus exact knowledge of the maze dynamics:

- same maze: the true shortest-path distance (in expert actions) from frame a's
  state to frame b's. For the expert's optimal video this *is* b − a, so the
  oracle is exact there; with a random prefix it may undercount.
- different mazes: the frames cannot show the gap. Frame a shows how many
  actions its maze still needs (h_a, the distance to its goal); frame b shows the
  fewest actions any start in its maze's first room needs to reach it (g_b).
  The oracle predicts the most frequent bucket for (h_a, g_b), counted on the
  pairs it is fitted on (the train split): the best any frame-pair classifier
  could do with those two facts.

Everything is read off the observations: walls, doors and goal from a maze's
first frame, agent pose and open doors from each frame.
"""

from __future__ import annotations

import multiprocessing
import os
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from stages.expert.bfs import (
    CELL_DOOR,
    CELL_FLOOR,
    CELL_GOAL,
    CELL_WALL,
    UNREACHABLE,
    distances_from,
    distances_to,
    encode_state,
    goal_states,
)
from stages.records import Frames
from stages.world.maze import OBJ_AGENT, OBJ_DOOR, OBJ_GOAL, OBJ_WALL, read_pose


def maze_tables(first_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From a maze's first frame: cell kinds, door ids (raster order) and the start room.

    Returns int8[W, W] kinds, int8[W, W] door ids (−1 elsewhere), bool[W, W] cells of
    the room the agent starts in (doors counted as walls).
    """
    obj = first_obs[..., 0]
    kind = np.full(obj.shape, CELL_FLOOR, dtype=np.int8)
    kind[obj == OBJ_WALL] = CELL_WALL
    kind[obj == OBJ_DOOR] = CELL_DOOR
    kind[obj == OBJ_GOAL] = CELL_GOAL
    door = np.full(obj.shape, -1, dtype=np.int8)
    xs, ys = np.nonzero(obj == OBJ_DOOR)
    door[xs, ys] = np.arange(len(xs))
    # Flood-fill the agent's room: grow through floor and goal until it stops.
    inside = (kind == CELL_FLOOR) | (kind == CELL_GOAL)
    room = obj == OBJ_AGENT
    while True:
        grown = room.copy()
        grown[1:] |= room[:-1]
        grown[:-1] |= room[1:]
        grown[:, 1:] |= room[:, :-1]
        grown[:, :-1] |= room[:, 1:]
        grown &= inside
        if (grown == room).all():
            return kind, door, room
        room = grown


def frame_states(obs: np.ndarray, door: np.ndarray) -> np.ndarray:
    """int64[F]: BFS state index (bfs.encode_state) of each frame of one maze."""
    door_xy = np.argwhere(door >= 0)  # raster order, as maze_tables numbers the doors
    x, y, direction, mask = read_pose(obs, door_xy, len(door_xy))
    return encode_state(obs.shape[1], x, y, direction, mask)


@dataclass
class FrameFacts:
    """Per frame of the video: what the dynamics say about it."""

    state: np.ndarray  # int64[F] state index within its maze
    to_goal: np.ndarray  # int32[F] h: fewest actions to its maze's goal
    from_start: np.ndarray  # int32[F] g: fewest actions from a start state of its maze


def maze_facts(obs: np.ndarray, cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, to_goal, from_start) of the frames uint8[T, W, W, 3] of one maze."""
    w = obs.shape[1]
    kind, door, room = maze_tables(obs[0])
    (gx,), (gy,) = np.nonzero(kind == CELL_GOAL)
    rx, ry = np.nonzero(room)
    starts = encode_state(w, rx[:, None], ry[:, None], np.arange(4)[None], 0).ravel()  # doors closed: mask 0
    s = frame_states(obs, door)
    to_goal = distances_to(kind, door, goal_states(w, int(gx), int(gy), int((door >= 0).sum())))[s]
    return s, to_goal, distances_from(kind, door, starts, cap)[s]


_SHARED: dict = {}  # the video, inherited by forked workers instead of pickled to them


def _facts_of_mazes(task: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    bounds, obs, cap = _SHARED["bounds"], _SHARED["obs"], _SHARED["cap"]
    return [maze_facts(obs[bounds[m] : bounds[m + 1]], cap) for m in range(*task)]


def frame_facts(
    frames: Frames, first_frame: np.ndarray, cap: int = UNREACHABLE, workers: int = 1, progress: bool = False
) -> FrameFacts:
    """BFS facts of every frame; `first_frame[m]` is maze m's first frame index.

    `from_start` is only searched up to `cap` actions (beyond: UNREACHABLE).
    One full backward BFS per maze, the stage's main cost, so `workers` processes help.
    """
    num_mazes = len(first_frame)
    _SHARED.update(bounds=np.append(first_frame, len(frames)), obs=frames.obs, cap=cap)
    step = max(1, -(-num_mazes // (8 * workers)))
    tasks = [(m, min(m + step, num_mazes)) for m in range(0, num_mazes, step)]
    parts = []
    bar = tqdm(total=num_mazes, desc="oracle", unit="maze", disable=not progress)
    try:
        if workers > 1 and len(tasks) > 1:
            distances_to(*maze_tables(frames.obs[0])[:2], np.zeros(1, np.int64))  # compile before forking
            with multiprocessing.get_context("fork").Pool(workers) as pool:
                for (lo, hi), chunk in zip(tasks, pool.imap(_facts_of_mazes, tasks)):
                    parts += chunk
                    bar.update(hi - lo)
        else:
            for lo, hi in tasks:
                parts += _facts_of_mazes((lo, hi))
                bar.update(hi - lo)
    finally:
        _SHARED.clear()
        bar.close()
    return FrameFacts(*(np.concatenate([p[i] for p in parts]) if parts else np.empty(0) for i in range(3)))


def within_maze_distance(frames: Frames, facts: FrameFacts, first_frame: np.ndarray, a, b) -> np.ndarray:
    """int32[N]: shortest-path distance from frame a's state to frame b's (same maze, a ≤ b).

    h_a − h_b ≤ d(a, b) ≤ b − a; when the bounds meet (always, on an optimal video)
    that is the answer, else a BFS from a's state settles it.
    """
    a, b = np.asarray(a), np.asarray(b)
    d = (facts.to_goal[a] - facts.to_goal[b]).astype(np.int32)
    open_pairs = np.flatnonzero(d != b - a)
    maze_id = frames.maze_id
    for m in np.unique(maze_id[a[open_pairs]]):
        lo = int(first_frame[m])
        kind, door, _ = maze_tables(frames.obs[lo])
        for i in open_pairs[maze_id[a[open_pairs]] == m]:
            d[i] = distances_from(kind, door, facts.state[a[i] : a[i] + 1])[facts.state[b[i]]]
    return d


def bucket_of(distance: np.ndarray, buckets: list[tuple[int, int]]) -> np.ndarray:
    """Index of the bucket holding each distance; one between buckets goes to the nearest."""
    lo = np.array([b[0] for b in buckets])
    hi = np.array([b[1] for b in buckets])
    d = np.asarray(distance)[:, None]
    gap = np.maximum(lo[None] - d, 0) + np.maximum(d - hi[None], 0)
    return gap.argmin(axis=1).astype(np.int8)


class PairOracle:
    """Predicts the bucket of frame pairs (see module docstring)."""

    def __init__(
        self,
        frames: Frames,
        first_frame: np.ndarray,
        buckets: list[tuple[int, int]],
        workers: int | None = None,
        progress: bool = False,
    ):
        self.frames, self.first_frame, self.buckets = frames, np.asarray(first_frame), buckets
        self.cap = max(hi for _, hi in buckets) + 1  # facts beyond the largest gap are all alike
        self.facts = frame_facts(frames, self.first_frame, self.cap, workers or os.cpu_count() or 1, progress)
        self.table = np.zeros((self.cap + 1, self.cap + 1, len(buckets)), dtype=np.int64)

    def _cross_features(self, a, b) -> tuple[np.ndarray, np.ndarray]:
        h = np.minimum(self.facts.to_goal[a], self.cap)
        g = np.minimum(self.facts.from_start[b], self.cap)
        return h, g

    def fit(self, a, b, bucket, same_maze) -> PairOracle:
        """Count buckets of the cross-maze pairs per (h_a, g_b)."""
        cross = ~np.asarray(same_maze)
        h, g = self._cross_features(np.asarray(a)[cross], np.asarray(b)[cross])
        np.add.at(self.table, (h, g, np.asarray(bucket)[cross]), 1)
        return self

    def predict(self, a, b, same_maze) -> np.ndarray:
        a, b, same = np.asarray(a), np.asarray(b), np.asarray(same_maze)
        out = np.empty(len(a), dtype=np.int8)
        if same.any():
            d = within_maze_distance(self.frames, self.facts, self.first_frame, a[same], b[same])
            out[same] = bucket_of(np.where(d == UNREACHABLE, self.cap, d), self.buckets)
        if (~same).any():
            h, g = self._cross_features(a[~same], b[~same])
            counts = self.table[h, g]
            fallback = int(self.table.sum(axis=(0, 1)).argmax())  # unseen (h, g): the commonest cross bucket
            out[~same] = np.where(counts.sum(axis=1) > 0, counts.argmax(axis=1), fallback)
        return out
