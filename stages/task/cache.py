"""Embeddings of maze states, each computed once.

The embedding reward compares φ(obs) with the next checkpoint's embedding at
every step, but an agent revisits the same few states of a maze constantly: a
16×16 maze has at most 2^6·W²·4 ≈ 65 000 states, and a policy sees far fewer.
So φ runs once per distinct state (maze, x, y, direction, open doors), in
batches, and every later visit is a lookup in an open-addressing hash table
(numba; a Python dict would cost more than the environment step itself).
Encoder cost grows with the number of distinct states seen, not with steps.
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np

#: frames uint8[N, W, W, 3] → embeddings float32[N, d]
Encoder = Callable[[np.ndarray], np.ndarray]

EMPTY = -1


@numba.njit(cache=True, inline="always")
def slot(keys, key):
    """Where `key` is, or the empty slot where it would go (linear probing)."""
    mask = keys.shape[0] - 1
    # murmur3's finaliser: keys of one state in different mazes differ only in
    # high bits, which a plain `key & mask` would drop. All-uint64 arithmetic
    # (numba would turn int64 × uint64 into float64).
    x = np.uint64(key)
    x ^= x >> np.uint64(33)
    x *= np.uint64(0xFF51AFD7ED558CCD)
    x ^= x >> np.uint64(33)
    h = np.int64(x & np.uint64(mask))
    while keys[h] != EMPTY and keys[h] != key:
        h = (h + 1) & mask
    return h


@numba.njit(cache=True)
def _lookup(keys, rows, query, out):
    for i in range(query.shape[0]):
        h = slot(keys, query[i])
        out[i] = rows[h] if keys[h] == query[i] else EMPTY


@numba.njit(cache=True)
def _insert(keys, rows, new_keys, new_rows):
    for i in range(new_keys.shape[0]):
        h = slot(keys, new_keys[i])
        keys[h] = new_keys[i]
        rows[h] = new_rows[i]


@numba.njit(cache=True, inline="always")
def state_key(maze, doors, x, y, direction, size):
    """One int64 per state (maze, open doors < 2^6, y, x, direction): of one state in the task's
    kernels (inlined, scalars: no call cost), of many from Python (int64 arrays)."""
    return (((maze * 64 + doors) * size + y) * size + x) * 4 + direction


def state_keys(maze: np.ndarray, door_mask: np.ndarray, pos: np.ndarray, direction: np.ndarray, size: int):
    """int64[N]: `state_key` of N states, `pos` int[N, 2] as (x, y)."""
    i64 = lambda a: np.ascontiguousarray(a, dtype=np.int64)  # noqa: E731  (one compiled signature)
    return state_key(i64(maze), i64(door_mask), i64(pos[:, 0]), i64(pos[:, 1]), i64(direction), size)


def check_embeddings(emb, n: int, what: str, dim: int | None = None) -> np.ndarray:
    """float32[n, d] or ValueError saying what the encoder returned instead."""
    emb = np.asarray(emb)
    if emb.ndim != 2 or emb.shape[0] != n or (dim is not None and emb.shape[1] != dim):
        want = f"[{n}, {dim if dim is not None else 'd'}]"
        raise ValueError(f"encoder returned shape {emb.shape} for {what}; expected {want}")
    if not np.issubdtype(emb.dtype, np.floating) or not np.isfinite(emb).all():
        raise ValueError(f"encoder returned non-finite or non-float values ({emb.dtype}) for {what}")
    return emb.astype(np.float32, copy=False)


class EmbeddingCache:
    """state key → row of `self.store` (float32[M, d]), filled by `encoder` on first sight.

    The task's step kernel probes `keys`/`rows` itself (`slot`) and hands the
    misses of a step to `insert_new` in one batch.
    """

    def __init__(self, encoder: Encoder, dim: int, capacity: int = 1 << 14):
        self.encoder, self.dim = encoder, dim
        self.keys = np.full(capacity, EMPTY, dtype=np.int64)
        self.rows = np.full(capacity, EMPTY, dtype=np.int64)
        self.store = np.zeros((1024, dim), dtype=np.float32)
        self.size = 0
        #: Frames passed to the encoder so far (the cost that must not grow with steps).
        self.frames_encoded = 0

    def insert_new(self, keys: np.ndarray, frames: np.ndarray) -> None:
        """Encode and store states not yet in the table: distinct `keys`, `frames[i]` state i's observation."""
        emb = check_embeddings(self.encoder(frames), len(keys), "new states", self.dim)
        self.frames_encoded += len(keys)
        rows = self._append(emb)
        self._grow(self.size)
        _insert(self.keys, self.rows, keys, rows)

    def rows_of(self, keys: np.ndarray) -> np.ndarray:
        """int64[N]: the row of `store` holding each key's embedding, EMPTY where the cache lacks it."""
        out = np.empty(len(keys), dtype=np.int64)
        _lookup(self.keys, self.rows, np.ascontiguousarray(keys, dtype=np.int64), out)
        return out

    def missing(self, keys: np.ndarray) -> np.ndarray:
        """bool[N]: which of `keys` the cache lacks."""
        return self.rows_of(keys) == EMPTY

    def add(self, keys: np.ndarray, emb: np.ndarray) -> None:
        """Store known embeddings of states (the first one of a repeated key wins)."""
        keys, first = np.unique(np.asarray(keys, dtype=np.int64), return_index=True)
        out = np.empty(len(keys), dtype=np.int64)
        _lookup(self.keys, self.rows, keys, out)
        new = out < 0
        rows = self._append(check_embeddings(emb[first[new]], int(new.sum()), "known states", self.dim))
        self._grow(self.size)
        _insert(self.keys, self.rows, keys[new], rows)

    def _append(self, emb: np.ndarray) -> np.ndarray:
        if self.size + len(emb) > len(self.store):
            bigger = np.zeros((max(2 * len(self.store), self.size + len(emb)), self.dim), dtype=np.float32)
            bigger[: self.size] = self.store[: self.size]
            self.store = bigger
        rows = np.arange(self.size, self.size + len(emb), dtype=np.int64)
        self.store[rows] = emb
        self.size += len(emb)
        return rows

    def _grow(self, entries: int) -> None:
        """Keep the table at most half full (probes stay short)."""
        if 2 * entries <= len(self.keys):
            return
        old_keys, old_rows = self.keys, self.rows
        used = old_keys != EMPTY
        capacity = len(old_keys)
        while 2 * entries > capacity:
            capacity *= 2
        self.keys = np.full(capacity, EMPTY, dtype=np.int64)
        self.rows = np.full(capacity, EMPTY, dtype=np.int64)
        _insert(self.keys, self.rows, old_keys[used], old_rows[used])
