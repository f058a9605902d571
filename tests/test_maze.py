"""The maze generator and the minigrid reference environment."""

import types
from collections import deque

import gymnasium
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.world import ENV_IDS, env_id, generate_layout, max_rooms
from stages.world.maze import MIN_ROOM, check_rooms
from stages.world.minigrid_env import RoomsMazeEnv


def reachable(free: np.ndarray, start) -> set:
    seen, queue = {tuple(start)}, deque([tuple(start)])
    while queue:
        x, y = queue.popleft()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (x + dx, y + dy)
            if free[n] and n not in seen:
                seen.add(n)
                queue.append(n)
    return seen


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), size=st.sampled_from([8, 16]))
def test_layout_is_a_chain_of_rooms(seed, size):
    lo, hi = (1, 2) if size == 8 else (3, 6)
    layout = generate_layout(np.random.default_rng(seed), size, lo, hi)
    rooms = layout.rooms
    assert lo <= len(rooms) <= hi
    assert len(layout.doors) == len(rooms) - 1
    assert len(set(layout.door_colors.tolist())) == len(layout.door_colors)
    assert all(r.w >= MIN_ROOM and r.h >= MIN_ROOM for r in rooms)
    assert layout.start_pos in rooms[0].cells()
    assert layout.goal_pos in rooms[-1].cells()
    assert layout.start_pos != layout.goal_pos
    walls = layout.walls
    assert walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()
    # Closed doors separate the rooms: from room k, opening doors 0..k-1 only, the
    # agent reaches rooms 0..k and nothing else; door k joins room k and k+1.
    for k in range(len(rooms)):
        free = ~walls
        for j, (x, y) in enumerate(layout.doors):
            free[x, y] = j < k
        cells = reachable(free, layout.start_pos)
        expected = {c for r in rooms[: k + 1] for c in r.cells()} | {tuple(d) for d in layout.doors[:k]}
        assert cells == expected


def test_room_capacity_and_range_checks():
    assert max_rooms(8) == 3 and max_rooms(16) == 7
    check_rooms(16, 3, 6)
    with pytest.raises(ValueError, match="impossible for a 8x8 grid"):
        check_rooms(8, 1, 4)
    with pytest.raises(ValueError):
        RoomsMazeEnv(size=8, min_rooms=2, max_rooms=1)


@pytest.mark.parametrize("name", sorted(ENV_IDS))
def test_registered_env_reproduces_maze_from_seed(name):
    env = gymnasium.make(name)
    obs, _ = env.reset(seed=123)
    size = ENV_IDS[name]["size"]
    assert env_id(size) == name
    assert obs.shape == (size, size, 3) and obs.dtype == np.uint8
    assert env.observation_space.contains(obs)
    again, _ = gymnasium.make(name).reset(seed=123)
    assert np.array_equal(obs, again)
    other, _ = env.reset(seed=124)
    assert not np.array_equal(obs, other)
    # The layout's own encoding is the minigrid observation at reset.
    assert np.array_equal(env.unwrapped.layout.encode(), other)


def test_observation_is_fully_observable_encoding():
    from minigrid.wrappers import FullyObsWrapper

    env = RoomsMazeEnv(size=16, min_rooms=3, max_rooms=6)
    # FullyObsWrapper's constructor wants minigrid's Dict space; its observation()
    # only reads env.unwrapped, which is all we need of it.
    wrapped = types.SimpleNamespace(unwrapped=env)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(200):
        # FullyObsWrapper computes the encoding from the grid: ours must match it.
        expected = FullyObsWrapper.observation(wrapped, {})["image"]
        assert np.array_equal(obs, expected)
        obs, _, terminated, truncated, _ = env.step(int(rng.choice([0, 1, 2, 2, 2, 5])))
        if terminated or truncated:
            obs, _ = env.reset(seed=6)


def test_unknown_grid_size():
    with pytest.raises(ValueError, match="no maze environment for grid size 12"):
        env_id(12)
