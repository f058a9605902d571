"""The BFS expert: action-optimal plans over the full state.

The state is (x, y, direction, set of open doors). Turning and toggling a door
cost one step each, as moving does, so a shortest path in this graph is optimal
in *actions* (the paper's point; its public code searched cells only). We
compute, for every state of a maze, the number of actions to the goal (`h`) with
one backward BFS from all goal states; then an optimal plan walks down `h`,
breaking ties among optimal actions with a seeded generator, so demonstrations
show the many optimal paths of a grid.

numba compiles the graph search, generating successors (forward) and
predecessors (backward) on the fly: in pure Python it would take tens of ms per
16×16 maze (up to 2⁵·16·16·4 ≈ 33 000 states), too slow for 10 000-maze datasets.
A state index is a bit field, so decoding it takes shifts rather than divisions.
"""

from __future__ import annotations

import numba
import numpy as np

from stages.world.maze import DIR_TO_VEC, MazeLayout

# minigrid's action indices.
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = 0, 1, 2, 3, 4, 5, 6
#: The actions the expert uses (the others never change the state of this world).
EXPERT_ACTIONS = np.array([LEFT, RIGHT, FORWARD, TOGGLE], dtype=np.int64)

CELL_WALL, CELL_FLOOR, CELL_DOOR, CELL_GOAL = 0, 1, 2, 3
UNREACHABLE = np.iinfo(np.int32).max


def cell_tables(layout: MazeLayout) -> tuple[np.ndarray, np.ndarray]:
    """int8[W, W] cell kinds and int8[W, W] door index (−1 where no door)."""
    kind = np.full((layout.size, layout.size), CELL_FLOOR, dtype=np.int8)
    kind[layout.walls] = CELL_WALL
    door = np.full((layout.size, layout.size), -1, dtype=np.int8)
    for k, (x, y) in enumerate(layout.doors):
        kind[x, y] = CELL_DOOR
        door[x, y] = k
    kind[layout.goal_pos] = CELL_GOAL
    return kind, door


def coord_bits(size: int) -> int:
    """Bits per coordinate in a state index (states are bit fields: shifts, not divisions)."""
    return max(1, (size - 1).bit_length())


def encode_state(size: int, x, y, direction, open_mask):
    """Index of a state, bit fields [open_mask | y | x | direction]; works on numpy arrays too."""
    b = coord_bits(size)
    return (((open_mask << b | y) << b | x) << 2) | direction


def decode_state(size: int, s: int) -> tuple[tuple[int, int], int, int]:
    """(pos, direction, open_mask) of a state index."""
    b = coord_bits(size)
    cm = (1 << b) - 1
    return ((s >> 2) & cm, (s >> (b + 2)) & cm), s & 3, s >> (2 * b + 2)


def goal_states(size: int, gx: int, gy: int, num_doors: int) -> np.ndarray:
    """Every state with the agent on the goal cell (any direction, any doors open)."""
    return np.array([encode_state(size, gx, gy, d, m) for m in range(1 << num_doors) for d in range(4)], dtype=np.int64)


@numba.njit(cache=True)
def _passable(kind, door, x, y, mask):
    """Can the agent stand on (x, y)? Floor, goal, or a door open in `mask`."""
    k = kind[x, y]
    return k == CELL_FLOOR or k == CELL_GOAL or (k == CELL_DOOR and (mask >> door[x, y]) & 1 == 1)


@numba.njit(cache=True)
def _successors(kind, door, bits, s, out):
    """Fill out[0:4] with the states EXPERT_ACTIONS lead to from s (s itself for a no-op)."""
    cm = (1 << bits) - 1
    d, x, y, mask = s & 3, (s >> 2) & cm, (s >> (bits + 2)) & cm, s >> (2 * bits + 2)
    base = s - d
    out[0] = base + (d + 3) % 4  # left
    out[1] = base + (d + 1) % 4  # right
    fx, fy = x + DIR_TO_VEC[d, 0], y + DIR_TO_VEC[d, 1]
    out[2] = s + ((fy - y) << (bits + 2)) + ((fx - x) << 2) if _passable(kind, door, fx, fy, mask) else s
    if kind[fx, fy] == CELL_DOOR:  # toggle
        out[3] = s + (((mask ^ (1 << door[fx, fy])) - mask) << (2 * bits + 2))
    else:
        out[3] = s


@numba.njit(cache=True)
def _predecessors(kind, door, bits, s, out):
    """Fill out[0:n] with the non-terminal states one expert action leads from to s; return n."""
    cm = (1 << bits) - 1
    d, x, y, mask = s & 3, (s >> 2) & cm, (s >> (bits + 2)) & cm, s >> (2 * bits + 2)
    n = 0
    here = kind[x, y] != CELL_GOAL  # turning or toggling on the goal never happens: it ends the episode
    base = s - d
    if here:
        out[0] = base + (d + 1) % 4  # came by turning left
        out[1] = base + (d + 3) % 4  # came by turning right
        n = 2
    bx, by = x - DIR_TO_VEC[d, 0], y - DIR_TO_VEC[d, 1]  # came forward from behind
    if kind[bx, by] != CELL_GOAL and _passable(kind, door, bx, by, mask):
        out[n] = s + ((by - y) << (bits + 2)) + ((bx - x) << 2)
        n += 1
    fx, fy = x + DIR_TO_VEC[d, 0], y + DIR_TO_VEC[d, 1]
    if here and kind[fx, fy] == CELL_DOOR:  # came by toggling the door in front
        out[n] = s + (((mask ^ (1 << door[fx, fy])) - mask) << (2 * bits + 2))
        n += 1
    return n


@numba.njit(cache=True)
def _bfs(kind, door, num_doors, sources, backward, max_depth):
    """int32[S]: fewest actions from any source (forward) or to any source (backward).

    States farther than `max_depth` stay UNREACHABLE (the search stops there).
    """
    bits = 1
    while (1 << bits) < kind.shape[0]:
        bits += 1
    cm = (1 << bits) - 1
    num_states = (1 << num_doors) << (2 * bits + 2)
    unreachable = np.iinfo(np.int32).max
    dist = np.full(num_states, unreachable, dtype=np.int32)
    queue = np.empty(num_states, dtype=np.int64)
    nxt = np.empty(4, dtype=np.int64)
    head, tail = 0, 0
    for s in sources:
        if dist[s] == unreachable:
            dist[s] = 0
            queue[tail] = s
            tail += 1
    while head < tail:
        s = queue[head]
        head += 1
        if dist[s] >= max_depth:
            break  # FIFO order: every later state is at least this far
        if backward:
            n = _predecessors(kind, door, bits, s, nxt)
        else:
            if kind[(s >> 2) & cm, (s >> (bits + 2)) & cm] == CELL_GOAL:
                continue  # the episode ends on the goal
            _successors(kind, door, bits, s, nxt)
            n = 4
        for i in range(n):
            t = nxt[i]
            if dist[t] == unreachable:
                dist[t] = dist[s] + 1
                queue[tail] = t
                tail += 1
    return dist


def _num_doors(door: np.ndarray) -> int:
    return int(door.max()) + 1 if (door >= 0).any() else 0


def distances_to(kind: np.ndarray, door: np.ndarray, targets, max_depth: int = UNREACHABLE) -> np.ndarray:
    """int32[S]: fewest expert actions from each state to any of `targets` (UNREACHABLE beyond max_depth)."""
    return _bfs(kind, door, _num_doors(door), np.asarray(targets, dtype=np.int64), True, max_depth)


def distances_from(kind: np.ndarray, door: np.ndarray, sources, max_depth: int = UNREACHABLE) -> np.ndarray:
    """int32[S]: fewest expert actions from any of `sources` to each state (UNREACHABLE beyond max_depth)."""
    return _bfs(kind, door, _num_doors(door), np.asarray(sources, dtype=np.int64), False, max_depth)


class MazeSolver:
    """Distances to the goal for every state of one maze, and optimal plans."""

    def __init__(self, layout: MazeLayout):
        self.layout = layout
        self.size = layout.size
        self.kind, self.door = cell_tables(layout)
        gx, gy = layout.goal_pos
        self.h = distances_to(self.kind, self.door, goal_states(self.size, gx, gy, len(layout.doors)))
        self._next = np.empty(4, dtype=np.int64)
        self._bits = coord_bits(self.size)

    @staticmethod
    def warm_up() -> None:
        """Compile the numba kernels (or load them from numba's cache)."""
        from stages.world.maze import generate_layout

        solver = MazeSolver(generate_layout(np.random.default_rng(0), 8, 1, 2))
        solver.successors(0)

    def successors(self, s: int) -> np.ndarray:
        """int64[4]: the states EXPERT_ACTIONS lead to from state s."""
        _successors(self.kind, self.door, self._bits, s, self._next)
        return self._next.copy()

    def state(self, pos: tuple[int, int], direction: int, open_mask: int = 0) -> int:
        return encode_state(self.size, int(pos[0]), int(pos[1]), int(direction), int(open_mask))

    def distance(self, pos: tuple[int, int], direction: int, open_mask: int = 0) -> int:
        """Fewest actions from this state to the goal."""
        return int(self.h[self.state(pos, direction, open_mask)])

    def plan(self, rng: np.random.Generator, pos, direction: int, open_mask: int = 0) -> list[int]:
        """An optimal action sequence to the goal; ties broken uniformly by `rng`."""
        s = self.state(pos, direction, open_mask)
        if self.h[s] == UNREACHABLE:
            raise RuntimeError(f"goal {self.layout.goal_pos} unreachable from {tuple(pos)}, dir {direction}")
        plan: list[int] = []
        while self.h[s] > 0:
            succ = self.successors(s)
            best = np.flatnonzero(self.h[succ] == self.h[s] - 1)
            i = best[0] if len(best) == 1 else best[int(rng.integers(len(best)))]
            plan.append(int(EXPERT_ACTIONS[i]))
            s = int(succ[i])
        return plan

    def random_prefix(self, rng: np.random.Generator, pos, direction: int, length: int):
        """`length` random expert actions that never step onto the goal.

        Returns (actions, (pos, direction, open_mask)) of the state reached.
        """
        s = self.state(pos, direction, 0)
        actions: list[int] = []
        for _ in range(length):
            succ = self.successors(s)
            allowed = np.flatnonzero(self.h[succ] != 0)
            i = allowed[int(rng.integers(len(allowed)))]
            actions.append(int(EXPERT_ACTIONS[i]))
            s = int(succ[i])
        return actions, decode_state(self.size, s)
