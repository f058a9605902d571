"""Smoke runs of the demos stage on tiny params, in tmp_path."""

import gymnasium
import numpy as np
import pytest
from PIL import Image

from stages.atomic import atomic_dir
from stages.demos import run_demos
from stages.errors import BadFileError
from stages.params import DemosParams
from stages.records import iter_mcap_images, read_frames, read_mazes, read_mcap_frames
from stages.world.render import render_frames


def build(tmp_path, dataset, demos, name="d", workers=1):
    out, report = tmp_path / name, tmp_path / f"{name}.json"
    summary = run_demos(dataset, demos, out, report, workers=workers)
    return out, summary


@pytest.mark.parametrize("name", ["tiny8", "tiny16"])
def test_demos_stage_smoke(tmp_path, tiny_datasets, tiny_demos, name):
    dataset = tiny_datasets[name]
    out, summary = build(tmp_path, dataset, tiny_demos)
    mazes, frames = read_mazes(out / "mazes.parquet"), read_frames(out / "frames.parquet")
    assert len(mazes) == dataset.mazes == summary["mazes"]
    assert len(frames) == summary["frames"] == int((mazes.expert_length + 1).sum())
    assert frames.obs.shape[1:] == (dataset.grid_size, dataset.grid_size, 3)
    assert np.array_equal(frames.index, np.arange(len(frames)))
    assert summary["expert_length"]["min"] == mazes.expert_length.min()
    assert (tmp_path / "d.json").exists()

    # Every demo replays in the minigrid env to its goal, frame for frame.
    for m in mazes.itertuples():
        sel = frames.maze_id == m.maze_id
        obs, actions, t = frames.obs[sel], frames.action[sel], frames.t[sel]
        assert np.array_equal(t, np.arange(len(t))) and m.first_frame == frames.index[sel][0]
        assert actions[-1] == -1 and (actions[:-1] >= 0).all()
        env = gymnasium.make(m.env_id, min_rooms=m.min_rooms, max_rooms=m.max_rooms)
        o, _ = env.reset(seed=int(m.seed))
        assert np.array_equal(o, obs[0])
        for k, a in enumerate(actions[:-1]):
            o, _, terminated, _, _ = env.step(int(a))
            assert np.array_equal(o, obs[k + 1])
            assert terminated == (k == len(actions) - 2)
        assert tuple(env.unwrapped.agent_pos) == (m.goal_x, m.goal_y)


def test_same_seed_same_bytes_any_workers(tmp_path, tiny_datasets, tiny_demos):
    dataset = tiny_datasets["tiny8"]
    a, _ = build(tmp_path, dataset, tiny_demos, "a", workers=1)
    b, _ = build(tmp_path, dataset, tiny_demos, "b", workers=2)
    for f in ("mazes.parquet", "frames.parquet", "demos.mcap"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    other, _ = build(tmp_path, dataset.__class__(**{**dataset.__dict__, "seed": 8}), tiny_demos, "c")
    assert (other / "frames.parquet").read_bytes() != (a / "frames.parquet").read_bytes()


def test_parquet_mcap_round_trip(tmp_path, tiny_datasets, tiny_demos):
    out, _ = build(tmp_path, tiny_datasets["tiny16"], tiny_demos)
    parquet, mcap = read_frames(out / "frames.parquet"), read_mcap_frames(out / "demos.mcap")
    for field in ("index", "maze_id", "t", "obs", "action"):
        assert np.array_equal(getattr(parquet, field), getattr(mcap, field)), field
    # Images: one per frame of the first image_mazes mazes, at the frames' clock.
    images = list(iter_mcap_images(out / "demos.mcap"))
    n = int((parquet.maze_id < tiny_demos.image_mazes).sum())
    assert len(images) == n
    first = np.asarray(Image.open(__import__("io").BytesIO(images[0][1])))
    assert np.array_equal(first, render_frames(parquet.obs[:1], tiny_demos.image_tile_px)[0])


def test_random_prefix(tmp_path, tiny_datasets):
    out, _ = build(tmp_path, tiny_datasets["tiny8"], DemosParams(random_prefix=5, image_mazes=0))
    mazes, frames = read_mazes(out / "mazes.parquet"), read_frames(out / "frames.parquet")
    assert (mazes.prefix_length == 5).all()
    assert len(frames) == int((mazes.expert_length + 6).sum())


def test_interrupted_output_leaves_nothing(tmp_path):
    target = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(target) as tmp:
            (tmp / "frames.parquet").write_bytes(b"partial")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    # An existing output survives an interrupted rewrite untouched.
    with atomic_dir(target) as tmp:
        (tmp / "x").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as tmp:
            (tmp / "x").write_text("new")
            raise RuntimeError
    assert (target / "x").read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["out"]


def test_read_frames_rejects_other_files(tmp_path):
    bad = tmp_path / "frames.parquet"
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"x": [1]}), bad)
    with pytest.raises(ValueError, match="not a frames file"):
        read_frames(bad)
    with pytest.raises(FileNotFoundError, match="run the demos stage first"):
        read_frames(tmp_path / "none.parquet")
    cut = tmp_path / "cut.parquet"  # a frames file cut short, as by a full disk: named, not pyarrow's raw error
    pq.write_table(pa.table({"x": list(range(1000))}), cut)
    cut.write_bytes(cut.read_bytes()[:300])
    with pytest.raises(BadFileError, match=r"cut\.parquet: not a readable Parquet file"):
        read_frames(cut)
