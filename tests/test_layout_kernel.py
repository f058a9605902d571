"""The numba layout draw (`layout_kernel.draw_layout`) is `generate_layout`, draw for draw."""

import numpy as np
import pytest
from gymnasium.utils import seeding

from stages.world.batched import BatchedRoomsMazeEnv
from stages.world.layout_kernel import (
    MAX_ROOMS,
    POSE_LEN,
    as_layout,
    bit_source,
    capacity_table,
    draw_layout,
    draw_layouts,
    layout_arrays,
)
from stages.world.maze import MAX_DOORS, MazeLayout, generate_layout, max_rooms


def assert_same_layout(a: MazeLayout, b: MazeLayout, where: str) -> None:
    assert (a.size, a.rooms, a.start_pos, a.start_dir, a.goal_pos) == (
        b.size,
        b.rooms,
        b.start_pos,
        b.start_dir,
        b.goal_pos,
    ), where
    assert a.doors.dtype == b.doors.dtype and np.array_equal(a.doors, b.doors), where
    assert a.door_colors.dtype == b.door_colors.dtype and np.array_equal(a.door_colors, b.door_colors), where


# Both grid sizes of the pipeline with their room ranges, every room count alone (one room: the
# goal skips the start; all seven on 16x16: no colour choice left), and odd sizes.
WORLDS = [(8, 1, 2), (8, 1, 1), (8, 2, 2), (16, 3, 6), (16, 1, max_rooms(16)), (16, 7, 7), (5, 1, 1), (11, 1, 4)]


@pytest.mark.parametrize(("size", "lo", "hi"), WORLDS)
def test_draw_layout_is_generate_layout(size, lo, hi):
    """Same layouts from the same seeds, and the generator left in the same state, draw after draw."""
    hi = min(hi, max_rooms(size))
    capacity = capacity_table(size)
    rooms, doors = np.zeros((MAX_ROOMS, 4), np.int64), np.zeros((MAX_DOORS, 2), np.int64)
    colors, pose = np.zeros(MAX_DOORS, np.int64), np.zeros(POSE_LEN, np.int64)
    for seed in range(400):
        ref, fast = np.random.default_rng(seed), np.random.default_rng(seed)
        if seed % 2:  # leave half a 64-bit word in the generator's 32-bit buffer first
            ref.integers(7)
            fast.integers(7)
        for draw in range(4):
            want = generate_layout(ref, size, lo, hi)
            got_rooms = draw_layout(*bit_source(fast), size, lo, hi, capacity, rooms, doors, colors, pose)
            assert got_rooms == len(want.rooms)
            where = f"size {size}, rooms {lo}..{hi}, seed {seed}, draw {draw}"
            assert_same_layout(as_layout(size, rooms, doors, colors, pose), want, where)
            assert fast.bit_generator.state == ref.bit_generator.state, where
        # Numpy's own draws go on from the same state afterwards.
        assert ref.integers(1 << 40) == fast.integers(1 << 40)


def test_draw_layouts_draws_each_env_from_its_generator():
    size, lo, hi, n = 16, 3, 6, 5
    rngs = [np.random.default_rng(100 + i) for i in range(n)]
    refs = [np.random.default_rng(100 + i) for i in range(n)]
    bits = np.array([bit_source(r) for r in rngs], dtype=np.int64)
    tables = (
        np.zeros((n, MAX_ROOMS, 4), np.int64),
        np.zeros((n, MAX_DOORS, 2), np.int64),
        np.zeros((n, MAX_DOORS), np.int64),
        np.zeros((n, POSE_LEN), np.int64),
    )
    envs = np.array([3, 0, 4], dtype=np.int64)
    assert draw_layouts(envs, bits, size, lo, hi, capacity_table(size), *tables) == -1
    for i in range(n):
        if i in envs:
            want = generate_layout(refs[i], size, lo, hi)
            assert_same_layout(as_layout(size, *(t[i] for t in tables)), want, f"env {i}")
        assert rngs[i].bit_generator.state == refs[i].bit_generator.state, f"env {i}"


def test_layout_arrays_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        layout = generate_layout(rng, 16, 1, max_rooms(16))
        assert_same_layout(as_layout(16, *layout_arrays(layout)), layout, "round trip")


def test_batched_env_plays_generate_layout_mazes():
    """After resets and autoresets, each env's maze is its generator's next `generate_layout` draw."""
    env = BatchedRoomsMazeEnv(num_envs=3, size=8, max_steps=5)
    env.reset(seed=11)
    refs = [seeding.np_random(11 + i)[0] for i in range(3)]  # what reset(seed=11) gives env i
    for episode in range(4):
        for i, layout in enumerate(env.layouts):
            assert_same_layout(layout, generate_layout(refs[i], 8, 1, 2), f"episode {episode}, env {i}")
        for _ in range(6):  # truncated after 5 steps, reset on the 6th
            env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="up to 64x64"):
        BatchedRoomsMazeEnv(num_envs=1, size=65, min_rooms=1, max_rooms=1)
