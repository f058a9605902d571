"""The BFS expert: action-optimal plans over the full state.

The state is (x, y, direction, set of open doors). Turning and toggling a door
cost one step each, as moving does, so a shortest path in this graph is optimal
in *actions* (the paper's point; its public code searched cells only). We
compute, for every state of a maze, the number of actions to the goal (`h`) with
one reverse BFS from all goal states; then an optimal plan walks down `h`,
breaking ties among optimal actions with a seeded generator, so demonstrations
show the many optimal paths of a grid.

numba compiles the graph search: in pure Python it would take tens of ms per
16×16 maze (≈ 30 000 states), too slow for the 10 000-maze datasets.
"""

from __future__ import annotations

import numba
import numpy as np

from stages.world.maze import DIR_TO_VEC, MazeLayout

# minigrid's action indices.
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = 0, 1, 2, 3, 4, 5, 6
#: The actions the expert uses, in this order in the successor table.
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


def encode_state(size: int, x: int, y: int, direction: int, open_mask: int) -> int:
    """Index of a state in the tables below."""
    return ((open_mask * size + y) * size + x) * 4 + direction


@numba.njit(cache=True)
def _step(kind, door, dir_vec, x, y, d, mask, action):
    """One minigrid transition of the maze (no-ops included), on plain ints."""
    if action == 0:
        return x, y, (d + 3) % 4, mask
    if action == 1:
        return x, y, (d + 1) % 4, mask
    fx, fy = x + dir_vec[d, 0], y + dir_vec[d, 1]
    k = kind[fx, fy]
    if action == 2:
        if k == 1 or k == 3 or (k == 2 and (mask >> door[fx, fy]) & 1):
            return fx, fy, d, mask
        return x, y, d, mask
    if action == 5 and k == 2:
        return x, y, d, mask ^ (1 << door[fx, fy])
    return x, y, d, mask


@numba.njit(cache=True)
def _successor_table(kind, door, dir_vec, num_doors, actions):
    """int32[S, A]: the state each expert action leads to (S = 2^D · W · W · 4)."""
    size = kind.shape[0]
    num_states = (1 << num_doors) * size * size * 4
    succ = np.empty((num_states, actions.shape[0]), dtype=np.int32)
    for mask in range(1 << num_doors):
        for y in range(size):
            for x in range(size):
                for d in range(4):
                    s = ((mask * size + y) * size + x) * 4 + d
                    for i in range(actions.shape[0]):
                        if kind[x, y] == 0 or kind[x, y] == 3:
                            succ[s, i] = s  # walls are never entered; the goal ends the episode
                        else:
                            nx, ny, nd, nm = _step(kind, door, dir_vec, x, y, d, mask, actions[i])
                            succ[s, i] = ((nm * size + ny) * size + nx) * 4 + nd
    return succ


@numba.njit(cache=True)
def _distance_to_goal(succ, goal_states, unreachable):
    """int32[S]: fewest actions from each state to any goal state (reverse BFS)."""
    num_states, num_actions = succ.shape
    # Reverse edges in CSR form.
    count = np.zeros(num_states + 1, dtype=np.int64)
    for s in range(num_states):
        for i in range(num_actions):
            t = succ[s, i]
            if t != s:
                count[t + 1] += 1
    for s in range(num_states):
        count[s + 1] += count[s]
    fill = count[:-1].copy()
    preds = np.empty(count[-1], dtype=np.int32)
    for s in range(num_states):
        for i in range(num_actions):
            t = succ[s, i]
            if t != s:
                preds[fill[t]] = s
                fill[t] += 1
    h = np.full(num_states, unreachable, dtype=np.int32)
    queue = np.empty(num_states, dtype=np.int32)
    head, tail = 0, 0
    for g in goal_states:
        h[g] = 0
        queue[tail] = g
        tail += 1
    while head < tail:
        t = queue[head]
        head += 1
        for j in range(count[t], count[t + 1]):
            s = preds[j]
            if h[s] == unreachable:
                h[s] = h[t] + 1
                queue[tail] = s
                tail += 1
    return h


class MazeSolver:
    """Distances to the goal for every state of one maze, and optimal plans."""

    def __init__(self, layout: MazeLayout):
        self.layout = layout
        self.size = layout.size
        self.num_doors = len(layout.doors)
        self.kind, self.door = cell_tables(layout)
        self.succ = _successor_table(self.kind, self.door, DIR_TO_VEC, self.num_doors, EXPERT_ACTIONS)
        gx, gy = layout.goal_pos
        goals = np.array(
            [encode_state(self.size, gx, gy, d, m) for m in range(1 << self.num_doors) for d in range(4)],
            dtype=np.int64,
        )
        self.h = _distance_to_goal(self.succ, goals, UNREACHABLE)

    @staticmethod
    def warm_up() -> None:
        """Compile the numba kernels (or load them from numba's cache)."""
        from stages.world.maze import generate_layout

        MazeSolver(generate_layout(np.random.default_rng(0), 8, 1, 2))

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
            best = np.flatnonzero(self.h[self.succ[s]] == self.h[s] - 1)
            i = best[0] if len(best) == 1 else best[int(rng.integers(len(best)))]
            plan.append(int(EXPERT_ACTIONS[i]))
            s = int(self.succ[s, i])
        return plan

    def random_prefix(self, rng: np.random.Generator, pos, direction: int, length: int):
        """`length` random expert actions that never step onto the goal.

        Returns (actions, (pos, direction, open_mask)) of the state reached.
        """
        s = self.state(pos, direction, 0)
        actions: list[int] = []
        for _ in range(length):
            allowed = [i for i in range(len(EXPERT_ACTIONS)) if self.h[self.succ[s, i]] != 0]
            i = allowed[int(rng.integers(len(allowed)))]
            actions.append(int(EXPERT_ACTIONS[i]))
            s = int(self.succ[s, i])
        d, rest = s % 4, s // 4
        x, rest = rest % self.size, rest // self.size
        y, mask = rest % self.size, rest // self.size
        return actions, ((x, y), d, mask)
