"""The pairs stage on tiny params, and the oracle against an independent search."""

import gymnasium
import numpy as np
import pytest
from minigrid_search import shortest_path

from stages.demos import run_demos
from stages.expert.oracle import PairOracle, within_maze_distance
from stages.pairs import run_pairs
from stages.params import DemosParams, PairsParams, ParamsError, SplitSizes
from stages.records import SPLITS, read_frames, read_mazes, read_pairs

TINY = PairsParams(sizes=SplitSizes(train=3000, val=1000, test=1000), shard_rows=1000, seed=3)


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory):
    """A 16×16 and an 8×8 video of 30 mazes each, and an 8×8 one with random prefixes."""
    from stages.params import DatasetParams

    root = tmp_path_factory.mktemp("demos")
    made = {}
    prefixed = DemosParams(random_prefix=6, image_mazes=0)
    for name, ds, demos in [
        ("d16", DatasetParams(grid_size=16, mazes=30, min_rooms=3, max_rooms=6, seed=5), DemosParams(image_mazes=0)),
        ("d8", DatasetParams(grid_size=8, mazes=30, min_rooms=1, max_rooms=2, seed=6), DemosParams(image_mazes=0)),
        ("d8p", DatasetParams(grid_size=8, mazes=8, min_rooms=1, max_rooms=2, seed=7), prefixed),
    ]:
        run_demos(ds, demos, root / name, root / f"{name}.json")
        made[name] = (ds, root / name)
    return made


def run(demos_dir, tmp_path, name="d16", pairs=TINY, out="pairs"):
    ds, path = demos_dir[name]
    return run_pairs(ds, pairs, path / "frames.parquet", tmp_path / out, tmp_path / f"{out}.json")


@pytest.mark.parametrize("split", ["maze", "video"])
def test_pairs_sizes_labels_and_splits(demos_dir, tmp_path, split):
    pairs = TINY.model_copy(update=dict(split=split))
    report = run(demos_dir, tmp_path, pairs=pairs)
    frames = read_frames(demos_dir["d16"][1] / "frames.parquet")
    mazes_of = {}
    for s in SPLITS:
        shards = sorted((tmp_path / "pairs" / s).glob("part-*.parquet"))
        assert len(shards) == -(-getattr(pairs.sizes, s) // pairs.shard_rows)
        p = read_pairs(tmp_path / "pairs" / s, num_frames=len(frames))
        assert len(p) == getattr(pairs.sizes, s) == report[s]["rows"]
        assert np.array_equal(p.dt, p.b - p.a) and (p.a <= p.b).all()
        lo = np.array([b[0] for b in pairs.buckets])[p.bucket]
        hi = np.array([b[-1] for b in pairs.buckets])[p.bucket]
        assert ((lo <= p.dt) & (p.dt <= hi)).all()
        assert np.array_equal(p.maze_a, frames.maze_id[p.a]) and np.array_equal(p.maze_b, frames.maze_id[p.b])
        assert np.array_equal(p.same_maze, p.maze_a == p.maze_b)
        # Buckets uniform within sampling noise (5 standard deviations).
        counts = np.bincount(p.bucket, minlength=len(pairs.buckets))
        expected = len(p) / len(pairs.buckets)
        assert (np.abs(counts - expected) < 5 * np.sqrt(expected)).all()
        mazes_of[s] = set(p.maze_a) | set(p.maze_b)
    if split == "maze":
        assert not (mazes_of["train"] & mazes_of["val"] or mazes_of["train"] & mazes_of["test"])
        assert not mazes_of["val"] & mazes_of["test"]
    assert report["train"]["oracle_accuracy"]["within_maze"] == 1.0
    assert 0 < report["test"]["oracle_accuracy"]["all"] <= 1


def test_no_cross_maze_pairs_when_disabled(demos_dir, tmp_path):
    # Buckets up to 4: a 3-maze split of 8×8 mazes may hold no maze 5+ frames long.
    pairs = TINY.model_copy(update=dict(cross_maze=False, buckets=[[0], [1], [2], [3, 4]]))
    report = run(demos_dir, tmp_path, name="d8", pairs=pairs)
    for s in SPLITS:
        assert read_pairs(tmp_path / "pairs" / s).same_maze.all()
        assert report[s]["oracle_accuracy"]["cross_maze"] is None


def test_same_seed_same_bytes(demos_dir, tmp_path):
    run(demos_dir, tmp_path, out="one")
    run(demos_dir, tmp_path, out="two")
    run(demos_dir, tmp_path, pairs=TINY.model_copy(update=dict(seed=4)), out="three")
    for s in SPLITS:
        for shard in sorted((tmp_path / "one" / s).iterdir()):
            assert shard.read_bytes() == (tmp_path / "two" / s / shard.name).read_bytes()
    assert (tmp_path / "one.json").read_text() == (tmp_path / "two.json").read_text()
    assert (tmp_path / "one/train/part-0000.parquet").read_bytes() != (
        tmp_path / "three/train/part-0000.parquet"
    ).read_bytes()


def independent_distance(mazes, frames, a: int, b: int) -> int:
    """Replay the demo up to frame a in minigrid, then search minigrid's own
    dynamics for the fewest actions to a state showing frame b's observation."""
    m = mazes.iloc[int(frames.maze_id[a])]
    env = gymnasium.make(m.env_id, min_rooms=int(m.min_rooms), max_rooms=int(m.max_rooms)).unwrapped
    env.reset(seed=int(m.seed))
    for i in range(int(m.first_frame), a):
        env.step(int(frames.action[i]))
    target = frames.obs[b]
    return shortest_path(env, lambda e, terminated: np.array_equal(e.gen_obs(), target))


@pytest.mark.parametrize("name", ["d8", "d8p", "d16"])
def test_oracle_exact_within_maze(demos_dir, name):
    path = demos_dir[name][1]
    frames, mazes = read_frames(path / "frames.parquet"), read_mazes(path / "mazes.parquet")
    rng = np.random.default_rng(0)
    a = rng.integers(len(frames) - 10, size=400)
    b = a + rng.integers(0, 11, size=400)
    keep = frames.maze_id[a] == frames.maze_id[b]
    a, b = a[keep][:25], b[keep][:25]
    first_frame = mazes.first_frame.to_numpy()
    oracle = PairOracle(frames, first_frame, TINY.bucket_ranges)
    d = within_maze_distance(frames, oracle.facts, first_frame, a, b)
    for i in range(len(a)):
        assert d[i] == independent_distance(mazes, frames, int(a[i]), int(b[i])), (a[i], b[i])
    if name != "d8p":
        assert np.array_equal(d, b - a)  # the expert is optimal: the video's gap is the true distance


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(buckets=[[0], [1, 3], [3, 5]]), r"pairs\.buckets\[2\] = \[3, 5\]: overlaps"),
        (dict(buckets=[]), r"pairs\.buckets: at least one bucket"),
        (dict(buckets=[[0], [2, 1]]), r"pairs\.buckets\[1\] = \[2, 1\]: must be \[d\] or \[lo, hi\]"),
        (dict(buckets=[[0], [5000]]), r"pairs\.buckets\[1\] = \[5000\]: no pair of the train split is 5000"),
        (dict(fractions=dict(train=0.8, val=0.1, test=0.2)), r"pairs\.fractions: train \+ val \+ test = 1\.1"),
        (dict(fractions=dict(train=0.98, val=0.01, test=0.01)), r"pairs\.fractions\.val = 0\.01: leaves no maze"),
    ],
)
def test_bad_params_write_nothing(demos_dir, tmp_path, change, message):
    with pytest.raises(ParamsError, match=message):
        from stages.params import build

        pairs = build(PairsParams, TINY.model_dump() | change, "pairs")
        run(demos_dir, tmp_path, pairs=pairs)
    assert list(tmp_path.iterdir()) == []


def test_within_maze_bucket_wider_than_any_maze(demos_dir, tmp_path):
    pairs = TINY.model_copy(update=dict(cross_maze=False, buckets=[[0], [100]]))
    with pytest.raises(ParamsError, match=r"pairs\.buckets\[1\] = \[100\].*longest maze has \d+ frames"):
        run(demos_dir, tmp_path, name="d8", pairs=pairs)
    assert list(tmp_path.iterdir()) == []


def test_read_pairs_errors(demos_dir, tmp_path):
    run(demos_dir, tmp_path)
    with pytest.raises(ValueError, match=r"part-0000\.parquet: references frame \d+, but the video has 5 frames"):
        read_pairs(tmp_path / "pairs" / "train", num_frames=5)
    with pytest.raises(FileNotFoundError, match="no pair shards"):
        read_pairs(tmp_path / "nothing")


def test_stage_commands_in_a_fresh_directory(tmp_path, monkeypatch):
    """`python -m stages.demos <ds>` then `python -m stages.pairs <ds>`, as dvc runs them."""
    import yaml

    from stages import demos, pairs

    raw = {
        "datasets": {"tiny": {"grid_size": 8, "mazes": 40, "min_rooms": 1, "max_rooms": 2, "seed": 1}},
        "demos": {"image_mazes": 1},
        "pairs": {
            "sizes": {"train": 2000, "val": 500, "test": 500},
            "fractions": {"train": 0.5, "val": 0.25, "test": 0.25},
        },
    }
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    monkeypatch.chdir(tmp_path)
    demos.main(["tiny", "--workers", "2"])
    pairs.main(["tiny"])
    assert (tmp_path / "reports/pairs/tiny.json").exists()
    assert len(read_pairs(tmp_path / "data/pairs/tiny/test")) == 500
