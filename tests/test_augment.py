"""The dihedral augmentation keeps what the TDC's labels are made of: the expert's distances."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.encoders.augment import Dihedral, dihedral_tables
from stages.expert.oracle import maze_facts
from stages.records import read_frames
from stages.world.maze import DIR_TO_VEC, OBJ_AGENT, read_pose


def transform_frames(obs: np.ndarray, k: int) -> np.ndarray:
    """uint8[N, W, W, 3] frames under transform k: a plain numpy reference `Dihedral` is held to."""
    cells, dirs = dihedral_tables(obs.shape[1])
    n, w = obs.shape[0], obs.shape[1]
    out = obs.reshape(n, w * w, 3)[:, cells[k]].reshape(obs.shape).copy()
    agent = out[..., 0] == OBJ_AGENT
    out[..., 2][agent] = dirs[k][out[..., 2][agent]]
    return out


@pytest.fixture(scope="module")
def videos(demos_dirs):
    """grid size → (obs, maze_id) of the tiny demos."""
    out = {}
    for size, (_, folder) in demos_dirs.items():
        f = read_frames(folder / "frames.parquet")
        out[size] = (np.asarray(f.obs), np.asarray(f.maze_id))
    return out


def test_eight_distinct_transforms_identity_first():
    cells, dirs = dihedral_tables(8)
    assert len({tuple(c) for c in cells}) == 8  # the whole dihedral group of the square
    assert np.array_equal(cells[0], np.arange(64)) and np.array_equal(dirs[0], np.arange(4))
    assert all(sorted(d) == [0, 1, 2, 3] for d in dirs)  # directions are permuted, none lost


@settings(max_examples=24, deadline=None)
@given(size=st.sampled_from([8, 16]), maze=st.integers(0, 2), k=st.integers(0, 7))
def test_a_transformed_video_has_the_same_expert_distances(videos, size, maze, k):
    """To-goal and from-start distances (the oracle's BFS) of every frame are unchanged, so the
    time difference of any pair is, and the agent's front cell moves with the cells."""
    obs, maze_id = videos[size]
    o = obs[maze_id == maze]
    t = transform_frames(o, k)
    _, to_goal, from_start = maze_facts(o, 12)
    _, to_goal_t, from_start_t = maze_facts(t, 12)
    assert np.array_equal(to_goal, to_goal_t) and np.array_equal(from_start, from_start_t)
    assert (t[..., 0] == OBJ_AGENT).sum() == len(o)
    assert np.array_equal(np.sort(t[..., :2].reshape(len(o), -1)), np.sort(o[..., :2].reshape(len(o), -1)))

    # The cell the agent faces holds the same object before and after.
    def faced(frames):
        x, y, d, _ = read_pose(frames, np.zeros((0, 2), np.int64), 0)
        step = DIR_TO_VEC[d]
        return frames[np.arange(len(frames)), x + step[:, 0], y + step[:, 1], 0]

    assert np.array_equal(faced(o), faced(t))


def test_torch_batch_transform_equals_the_reference(videos):
    obs, _ = videos[16]
    obs = obs[:40]
    k = torch.arange(len(obs)) % 8
    got = Dihedral(16, torch.device("cpu"))(torch.from_numpy(obs.copy()), k).numpy()
    want = np.stack([transform_frames(obs[i : i + 1], i % 8)[0] for i in range(len(obs))])
    assert np.array_equal(got, want)
    g = torch.Generator().manual_seed(3)
    draws = Dihedral(16, torch.device("cpu")).draw(4000, g)
    assert set(draws.tolist()) == set(range(8))
