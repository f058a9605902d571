"""`generate_layout` as a numba kernel: the same mazes from the same generator, many times faster.

The batched env draws a maze at every autoreset; `maze.generate_layout`'s time
there is nearly all numpy's per-call overhead on its dozen small draws.
`draw_layout` makes the same draws, in the same order, from the same
bit generator: it calls the generator's own C `next_uint32` through the
pointers numpy publishes (`bit_generator.ctypes`), so the generator's state,
its 32-bit half-word buffer included, moves exactly as under numpy, and it
turns those words into integers with numpy's algorithms:
    integers(lo, hi)           Lemire's bounded draw on 32-bit words (ranges < 2^32)
    choice(n, k, replace=False)   Floyd's sampling, then a Fisher–Yates shuffle of
                               the k picks with the same bounded draw (numpy's path
                               for populations ≤ 10 000)
Not numba's own `np.random.Generator` support: it unboxes a generator on every
call (three `ctypes.cast`s, slow), and its `shuffle` draws by masked rejection,
where `choice` uses Lemire's method.

`generate_layout` stays the readable reference (the minigrid env, the demos
stage and the expert use it); tests/test_layout_kernel.py holds the two equal,
layouts and the generator's state after the draw, over many seeds and both
grid sizes.

A drawn maze is four small arrays (one row each of the batch's tables):
    rooms  int64[MAX_ROOMS, 4]   (x0, y0, w, h) of room k
    doors  int64[MAX_DOORS, 2]   (x, y) of door k
    colors int64[MAX_DOORS]      colour of door k
    pose   int64[POSE_LEN]       rooms, start x, y, direction, goal x, y (columns below)
"""

from __future__ import annotations

import ctypes
from functools import cache

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from stages.world.maze import MAX_DOORS, MIN_ROOM, NUM_COLORS, MazeLayout, Room, room_capacity

MAX_ROOMS = MAX_DOORS + 1
#: Columns of `pose`.
NUM_ROOMS, START_X, START_Y, START_DIR, GOAL_X, GOAL_Y = range(6)
POSE_LEN = 6
#: Most cuts of one region: 2 axes × (lengths < size) × 2 sides, for size ≤ MAX_SIZE.
MAX_SIZE = 64
MAX_CUTS = 4 * MAX_SIZE


def bit_source(rng: np.random.Generator) -> tuple[int, int]:
    """(address of the bit generator's C `next_uint32`, address of its state), as `draw_layout` takes them.

    The caller keeps `rng` alive while a kernel uses them.
    """
    interface = rng.bit_generator.ctypes
    return _function_address(interface.next_uint32), interface.state_address


def _function_address(fn) -> int:
    return ctypes.cast(fn, ctypes.c_void_p).value


@intrinsic
def _next_uint32(typingctx, fn, state):
    """The C call `fn(state)`: uint32 (*)(void *), both given as addresses."""
    sig = types.uint32(types.intp, types.intp)

    def codegen(context, builder, signature, args):
        void_p = ir.IntType(8).as_pointer()
        fn_type = ir.FunctionType(ir.IntType(32), [void_p])
        call = builder.inttoptr(args[0], fn_type.as_pointer())
        return builder.call(call, [builder.inttoptr(args[1], void_p)])

    return sig, codegen


@numba.njit(cache=True, inline="always")
def _integers(fn, state, low, high):
    """`Generator.integers(low, high)` (int64, high − low ≤ 2^32 − 1): numpy's Lemire draw on 32-bit words.

    All in uint64 (numba would turn int64 × uint64 into float64).
    """
    r = np.uint64(high - low - 1)  # numpy's rng: the largest offset
    if r == 0:
        return low  # numpy draws nothing then
    excl = r + np.uint64(1)
    m = np.uint64(_next_uint32(fn, state)) * excl
    leftover = m & np.uint64(0xFFFFFFFF)
    if leftover < excl:
        threshold = (np.uint64(0xFFFFFFFF) - r) % excl
        while leftover < threshold:
            m = np.uint64(_next_uint32(fn, state)) * excl
            leftover = m & np.uint64(0xFFFFFFFF)
    return low + np.int64(m >> np.uint64(32))


@cache
def capacity_table(size: int) -> np.ndarray:
    """int64[size, size]: `room_capacity(w, h)` for every region of an N×N grid (w, h ≥ 1)."""
    table = np.zeros((size, size), dtype=np.int64)
    for w in range(1, size):
        for h in range(1, size):
            table[w, h] = room_capacity(w, h)
    table.flags.writeable = False
    return table


@numba.njit(cache=True)
def draw_layout(fn, state, size, min_rooms, max_rooms, capacity, rooms, doors, colors, pose):
    """Draw one maze as `generate_layout(rng, size, min_rooms, max_rooms)` does, into the four arrays.

    (fn, state) = `bit_source(rng)`. The caller checks the rooms range
    (`maze.check_rooms`) and that size ≤ MAX_SIZE.
    Returns the number of rooms, or −1 if a region had no cut left (where
    `generate_layout` would raise).
    """
    num_rooms = _integers(fn, state, min_rooms, max_rooms + 1)
    lo = np.array([1, 1])  # the region left to cut, [lo, hi) per axis
    hi = np.array([size - 1, size - 1])
    wall_axis = np.empty(MAX_DOORS, np.int64)
    wall_at = np.empty(MAX_DOORS, np.int64)
    cuts = np.empty((MAX_CUTS, 3), np.int64)  # (axis, side, length), in `maze._cut_options`' order
    forbidden_axis, forbidden_side = -1, -1
    for k in range(num_rooms - 1):
        w, h, rooms_left = hi[0] - lo[0], hi[1] - lo[1], num_rooms - k - 1
        n = 0
        for axis in range(2):
            extent = w if axis == 0 else h
            for length in range(MIN_ROOM, extent - MIN_ROOM):
                rest_w = w - (length + 1) * (axis == 0)
                rest_h = h - (length + 1) * (axis == 1)
                if capacity[rest_w, rest_h] < rooms_left:
                    continue
                for side in range(2):
                    if axis != forbidden_axis or side != forbidden_side:
                        cuts[n, 0], cuts[n, 1], cuts[n, 2] = axis, side, length
                        n += 1
        if n == 0:
            return -1
        c = _integers(fn, state, 0, n)
        axis, side, length = cuts[c, 0], cuts[c, 1], cuts[c, 2]
        rlo0, rlo1, rhi0, rhi1 = lo[0], lo[1], hi[0], hi[1]
        if side == 0:  # the room takes the low end, the wall follows it
            wall = lo[axis] + length
            lo[axis] = wall + 1
            if axis == 0:
                rhi0 = wall
            else:
                rhi1 = wall
        else:
            wall = hi[axis] - length - 1
            hi[axis] = wall
            if axis == 0:
                rlo0 = wall + 1
            else:
                rlo1 = wall + 1
        rooms[k, 0], rooms[k, 1], rooms[k, 2], rooms[k, 3] = rlo0, rlo1, rhi0 - rlo0, rhi1 - rlo1
        wall_axis[k], wall_at[k] = axis, wall
        forbidden_axis, forbidden_side = axis, 1 - side
    last = num_rooms - 1
    rooms[last, 0], rooms[last, 1], rooms[last, 2], rooms[last, 3] = lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]

    for k in range(num_rooms - 1):
        axis, other = wall_axis[k], 1 - wall_axis[k]
        # Door k: on the wall, where both rooms' interiors meet it (rooms[k, other] is x0 or y0).
        a_lo, a_hi = rooms[k, other], rooms[k, other] + rooms[k, 2 + other]
        b_lo, b_hi = rooms[k + 1, other], rooms[k + 1, other] + rooms[k + 1, 2 + other]
        doors[k, axis], doors[k, other] = wall_at[k], _integers(fn, state, max(a_lo, b_lo), min(a_hi, b_hi))

    # rng.choice(NUM_COLORS, size=d, replace=False), numpy's way for small populations:
    # Floyd's algorithm (pick in [0, j] for j = n − d … n − 1; j itself if the pick is
    # taken), then a Fisher–Yates shuffle of the d picks from the last, with the
    # same bounded draws as `integers` (numpy's `_shuffle_int`).
    d = num_rooms - 1
    for j in range(NUM_COLORS - d, NUM_COLORS):
        pick = _integers(fn, state, 0, j + 1)
        for q in range(j - NUM_COLORS + d):
            if colors[q] == pick:
                pick = j
                break
        colors[j - NUM_COLORS + d] = pick
    for q in range(d - 1, 0, -1):
        j = _integers(fn, state, 0, q + 1)
        colors[q], colors[j] = colors[j], colors[q]

    # Start anywhere in the first room; goal anywhere in the last but the start (x-major cell order).
    fw, fh = rooms[0, 2], rooms[0, 3]
    i = _integers(fn, state, 0, fw * fh)
    sx, sy = rooms[0, 0] + i // fh, rooms[0, 1] + i % fh
    sd = _integers(fn, state, 0, 4)
    lw, lh = rooms[last, 2], rooms[last, 3]
    if num_rooms == 1:
        i = _integers(fn, state, 0, lw * lh - 1)
        skip = (sx - rooms[last, 0]) * lh + (sy - rooms[last, 1])
        i += i >= skip
    else:
        i = _integers(fn, state, 0, lw * lh)
    pose[NUM_ROOMS], pose[START_X], pose[START_Y], pose[START_DIR] = num_rooms, sx, sy, sd
    pose[GOAL_X], pose[GOAL_Y] = rooms[last, 0] + i // lh, rooms[last, 1] + i % lh
    return num_rooms


@numba.njit(cache=True)
def draw_layouts(envs, bits, size, min_rooms, max_rooms, capacity, rooms, doors, colors, pose):
    """`draw_layout` for each env i in envs, from its generator bits[i] = `bit_source(rng_i)`, into row i
    of the tables (the four arrays with a leading env axis). One call for all the envs an autoreset
    restarts. Returns the first env whose draw failed, or −1."""
    for j in range(envs.shape[0]):
        i = envs[j]
        if (
            draw_layout(
                bits[i, 0], bits[i, 1], size, min_rooms, max_rooms, capacity, rooms[i], doors[i], colors[i], pose[i]
            )
            < 0
        ):
            return i
    return -1


def layout_arrays(layout: MazeLayout) -> tuple[np.ndarray, ...]:
    """The four arrays of a `MazeLayout` (the inverse of `as_layout`)."""
    r = len(layout.rooms)
    rooms = np.zeros((MAX_ROOMS, 4), dtype=np.int64)
    rooms[:r] = [(room.x0, room.y0, room.w, room.h) for room in layout.rooms]
    doors = np.zeros((MAX_DOORS, 2), dtype=np.int64)
    doors[: r - 1] = layout.doors
    colors = np.zeros(MAX_DOORS, dtype=np.int64)
    colors[: r - 1] = layout.door_colors
    pose = np.zeros(POSE_LEN, dtype=np.int64)
    pose[[NUM_ROOMS, START_X, START_Y, START_DIR, GOAL_X, GOAL_Y]] = (
        r,
        *layout.start_pos,
        layout.start_dir,
        *layout.goal_pos,
    )
    return rooms, doors, colors, pose


def as_layout(size: int, rooms: np.ndarray, doors: np.ndarray, colors: np.ndarray, pose: np.ndarray) -> MazeLayout:
    """The `MazeLayout` of a maze `draw_layout` drew (its four arrays)."""
    r = int(pose[NUM_ROOMS])
    return MazeLayout(
        size=size,
        rooms=tuple(Room(*map(int, row)) for row in rooms[:r]),
        doors=doors[: r - 1].astype(np.int64),
        door_colors=colors[: r - 1].astype(np.int64),
        start_pos=(int(pose[START_X]), int(pose[START_Y])),
        start_dir=int(pose[START_DIR]),
        goal_pos=(int(pose[GOAL_X]), int(pose[GOAL_Y])),
    )
