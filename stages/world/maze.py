"""The maze layout: R rectangular rooms chained by doors inside an N×N grid.

A layout is pure data (numpy arrays), generated from one `numpy.random.Generator`.
The minigrid environment (`minigrid_env.py`) builds its `Grid` from it, the BFS
expert plans on it, and any batched implementation of the dynamics can read it,
so every implementation sees the same maze for the same seed.

Construction (guillotine cuts): start with the grid's interior as one region;
cut room 0 off one side of it with a wall, then room 1 off the rest, and so on;
what is left is the last room. Room k+1 is never cut from the side opposite
room k, so consecutive rooms always share a wall, and door k sits on that shared
wall: the rooms form a chain 0 → 1 → … → R−1 and every maze is solvable.

Coordinates follow minigrid: `(x, y)`, arrays indexed `[x, y]`, x to the right,
y down.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

#: Smallest room interior, in cells per side.
MIN_ROOM = 2
#: minigrid has six colours; doors get distinct ones.
NUM_COLORS = 6
MAX_DOORS = NUM_COLORS

# minigrid's encoding (minigrid.core.constants), repeated here as plain ints so
# that numba code and numpy code can use them without importing minigrid.
OBJ_EMPTY, OBJ_WALL, OBJ_DOOR, OBJ_GOAL, OBJ_AGENT = 1, 2, 4, 8, 10
COLOR_RED, COLOR_GREEN, COLOR_GREY = 0, 1, 5
DOOR_OPEN, DOOR_CLOSED = 0, 1
#: DIR_TO_VEC of minigrid: 0 = right (+x), 1 = down (+y), 2 = left, 3 = up.
DIR_TO_VEC = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)


@dataclass(frozen=True)
class Room:
    """Interior of a room: cells x0 ≤ x < x0 + w, y0 ≤ y < y0 + h."""

    x0: int
    y0: int
    w: int
    h: int

    def cells(self) -> list[tuple[int, int]]:
        return [(x, y) for x in range(self.x0, self.x0 + self.w) for y in range(self.y0, self.y0 + self.h)]


@dataclass(frozen=True)
class MazeLayout:
    """One maze. `doors[k]` joins `rooms[k]` and `rooms[k + 1]`."""

    size: int
    rooms: tuple[Room, ...]
    doors: np.ndarray  # int64[D, 2]: (x, y) of door k, D = len(rooms) − 1
    door_colors: np.ndarray  # int64[D]: minigrid colour index of door k, all distinct
    start_pos: tuple[int, int]
    start_dir: int
    goal_pos: tuple[int, int]

    @property
    def walls(self) -> np.ndarray:
        """bool[size, size]: True where a wall stands."""
        free = np.zeros((self.size, self.size), dtype=bool)
        for r in self.rooms:
            free[r.x0 : r.x0 + r.w, r.y0 : r.y0 + r.h] = True
        for x, y in self.doors:
            free[x, y] = True
        return ~free

    def encode(self) -> np.ndarray:
        """uint8[size, size, 3]: minigrid's full-grid encoding of the initial state
        (all doors closed), agent cell included, as `FullyObsWrapper` lays it out."""
        grid = np.zeros((self.size, self.size, 3), dtype=np.uint8)
        grid[..., 0] = OBJ_EMPTY
        walls = self.walls
        grid[walls] = (OBJ_WALL, COLOR_GREY, 0)
        for (x, y), c in zip(self.doors, self.door_colors):
            grid[x, y] = (OBJ_DOOR, c, DOOR_CLOSED)
        grid[self.goal_pos] = (OBJ_GOAL, COLOR_GREEN, 0)
        grid[self.start_pos] = (OBJ_AGENT, COLOR_RED, self.start_dir)
        return grid


def walkable(frame: np.ndarray) -> np.ndarray:
    """bool[W, W]: the cells an agent may stand on (floor and the goal; doors aside)."""
    return (frame[..., 0] == OBJ_EMPTY) | (frame[..., 0] == OBJ_GOAL)


def agent_poses(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cells int64[4·N, 2], direction int64[4·N]): each of `cells` (int[N, 2]) facing each way in turn."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    return np.repeat(cells, 4, axis=0), np.tile(np.arange(4, dtype=np.int64), len(cells))


def with_agent(floor: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """uint8[4·N, W, W, 3]: the frame `floor` (no agent on it) with the agent in each of `agent_poses(cells)`."""
    cells, direction = agent_poses(cells)
    frames = np.repeat(floor[None], len(cells), axis=0)
    frames[np.arange(len(cells)), cells[:, 0], cells[:, 1]] = np.stack(
        [np.full(len(cells), OBJ_AGENT), np.full(len(cells), COLOR_RED), direction], axis=1
    )
    return frames


def read_pose(obs: np.ndarray, door_xy: np.ndarray, num_doors) -> tuple[np.ndarray, ...]:
    """What full observations show of the agent: x, y, direction and the open-door mask.

    obs uint8[F, W, W, 3]; door_xy int[D, 2] (one maze) or int[F, D, 2] (per frame):
    bit k of the mask is door k, open when its cell shows an open door or the agent
    (who can only stand in an open door); slots k ≥ num_doors (scalar or int[F]) are
    ignored. Returns int64 arrays of length F.
    """
    f, w = obs.shape[:2]
    flat = (obs[..., 0] == OBJ_AGENT).reshape(f, w * w).argmax(axis=1)
    x, y = flat // w, flat % w
    direction = obs[np.arange(f), x, y, 2].astype(np.int64)
    door_xy = np.broadcast_to(door_xy, (f, *np.shape(door_xy)[-2:]))
    d = door_xy.shape[1]
    cell = obs[np.arange(f)[:, None], door_xy[..., 0], door_xy[..., 1]]  # [F, D, 3]
    is_open = ((cell[..., 0] == OBJ_DOOR) & (cell[..., 2] == DOOR_OPEN)) | (cell[..., 0] == OBJ_AGENT)
    is_open &= np.arange(d) < np.reshape(num_doors, (-1, 1))
    mask = (is_open.astype(np.int64) << np.arange(d, dtype=np.int64)).sum(axis=1)
    return x.astype(np.int64), y.astype(np.int64), direction, mask


@cache
def room_capacity(w: int, h: int) -> int:
    """Most rooms of at least MIN_ROOM×MIN_ROOM that guillotine cuts fit in a w×h interior."""
    best = 1
    if w >= 2 * MIN_ROOM + 1:
        best = max(best, 1 + room_capacity(w - MIN_ROOM - 1, h))
    if h >= 2 * MIN_ROOM + 1:
        best = max(best, 1 + room_capacity(w, h - MIN_ROOM - 1))
    return best


def max_rooms(size: int) -> int:
    """Most rooms an N×N grid can hold (limited by space and by distinct door colours)."""
    if size < MIN_ROOM + 2:
        return 0
    return min(room_capacity(size - 2, size - 2), MAX_DOORS + 1)


def check_rooms(size: int, min_rooms: int, max_rooms_: int) -> None:
    """Raise ValueError unless 1 ≤ min_rooms ≤ max_rooms ≤ max_rooms(size)."""
    cap = max_rooms(size)
    if not 1 <= min_rooms <= max_rooms_ <= cap:
        raise ValueError(
            f"rooms range [{min_rooms}, {max_rooms_}] impossible for a {size}x{size} grid: "
            f"need 1 <= min_rooms <= max_rooms <= {cap}"
        )


@cache
def _cut_options(w: int, h: int, rooms_left: int, forbidden: tuple[int, int] | None) -> tuple:
    """Every (axis, side, length) cut of a w×h region that leaves room for `rooms_left` more rooms.

    Cached: a grid size has only a few hundred distinct regions, and this loop
    was most of the cost of drawing a maze (batched envs draw one per reset).
    """
    options = []
    for axis in (0, 1):
        extent = (w, h)[axis]
        for length in range(MIN_ROOM, extent - MIN_ROOM):
            rest = [w, h]
            rest[axis] -= length + 1
            if room_capacity(*rest) < rooms_left:
                continue
            for side in (0, 1):
                if (axis, side) != forbidden:
                    options.append((axis, side, length))
    return tuple(options)


def _cell(room: Room, i: int) -> tuple[int, int]:
    """The i-th cell of `room.cells()` (x-major order), without building the list."""
    return room.x0 + i // room.h, room.y0 + i % room.h


def generate_layout(rng: np.random.Generator, size: int, min_rooms: int, max_rooms_: int) -> MazeLayout:
    """Draw one maze: the number of rooms, the cuts, the doors, start and goal."""
    check_rooms(size, min_rooms, max_rooms_)
    num_rooms = int(rng.integers(min_rooms, max_rooms_ + 1))
    # Region left to cut, as [lo, hi) per axis.
    lo, hi = [1, 1], [size - 1, size - 1]
    rooms: list[Room] = []
    walls: list[tuple[int, int]] = []  # (axis, coordinate) of the wall after room k
    forbidden: tuple[int, int] | None = None  # (axis, side) that would break the chain
    for k in range(num_rooms - 1):
        options = _cut_options(hi[0] - lo[0], hi[1] - lo[1], num_rooms - k - 1, forbidden)
        axis, side, length = options[int(rng.integers(len(options)))]
        rlo, rhi = list(lo), list(hi)
        if side == 0:  # room takes the low end, the wall follows it
            rhi[axis] = lo[axis] + length
            wall = rhi[axis]
            lo[axis] = wall + 1
        else:
            rlo[axis] = hi[axis] - length
            wall = rlo[axis] - 1
            hi[axis] = wall
        rooms.append(Room(rlo[0], rlo[1], rhi[0] - rlo[0], rhi[1] - rlo[1]))
        walls.append((axis, wall))
        # The next room must touch this wall: cutting it from the far side would not.
        forbidden = (axis, 1 - side)
    rooms.append(Room(lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]))

    doors = np.zeros((num_rooms - 1, 2), dtype=np.int64)
    for k, (axis, wall) in enumerate(walls):
        a, b = rooms[k], rooms[k + 1]
        other = 1 - axis
        # Door k lies on the wall, where both rooms' interiors meet it.
        a_lo, a_hi = (a.x0, a.x0 + a.w) if other == 0 else (a.y0, a.y0 + a.h)
        b_lo, b_hi = (b.x0, b.x0 + b.w) if other == 0 else (b.y0, b.y0 + b.h)
        pos = int(rng.integers(max(a_lo, b_lo), min(a_hi, b_hi)))
        doors[k, axis], doors[k, other] = wall, pos
    door_colors = rng.choice(NUM_COLORS, size=num_rooms - 1, replace=False).astype(np.int64)

    first, last = rooms[0], rooms[-1]
    start = _cell(first, int(rng.integers(first.w * first.h)))
    start_dir = int(rng.integers(4))
    # The goal: any cell of the last room but the start (they share a room only when R = 1).
    if num_rooms == 1:
        i = int(rng.integers(last.w * last.h - 1))
        skip = (start[0] - last.x0) * last.h + (start[1] - last.y0)
        goal = _cell(last, i + (i >= skip))
    else:
        goal = _cell(last, int(rng.integers(last.w * last.h)))
    return MazeLayout(size, tuple(rooms), doors, door_colors, start, start_dir, goal)
