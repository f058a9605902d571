"""Stage `analysis`: k and ρ on known geometry, the Euclidean k, a smoke run, bad encoder files."""

import json

import numpy as np
import pytest
from tiny import write_demos, write_encoder

from stages.analysis import (
    REPRESENTATIONS,
    correlations,
    distance_matrices,
    maze_states,
    run_analysis,
    state_separation,
    triangle_fraction,
)  # fmt: skip
from stages.encoders import EncoderFileError
from stages.pairs import run_pairs
from stages.params import AnalysisParams, DatasetParams, PairsParams, SplitSizes
from stages.records import read_frames, read_mazes
from stages.world.maze import OBJ_AGENT, OBJ_EMPTY, OBJ_GOAL

TINY = AnalysisParams(mazes=3, triplets_per_maze=500, pairs=400, pca_mazes=2)


def test_points_on_a_line_are_collinear_and_perfectly_correlated():
    t = np.arange(10.0)
    z = np.stack([2.0 * t + 1.0, np.zeros(10)], axis=1)  # on a line, not through the origin
    _, euclid = distance_matrices(z)
    np.testing.assert_allclose(euclid, 2.0 * np.abs(t[:, None] - t[None, :]))
    ordered = np.array([[0, 3, 9], [2, 2, 5], [1, 4, 8]])  # a ≤ b ≤ c: d(a, c) = d(a, b) + d(b, c) exactly
    assert triangle_fraction(euclid, ordered) == 1.0
    a, b = np.triu_indices(10, 1)
    assert correlations(euclid[a, b], b - a) == {"pearson": 1.0, "spearman": 1.0}


def test_points_on_a_circle_break_the_cosine_triangle_inequality_as_computed_by_hand():
    step = 0.1  # radians between consecutive frames
    theta = step * np.arange(12)
    cosine, _ = distance_matrices(np.stack([np.cos(theta), np.sin(theta)], axis=1))
    np.testing.assert_allclose(cosine, 1 - np.cos(theta[:, None] - theta[None, :]), atol=1e-12)
    # 1 − cos 2x > 2 (1 − cos x) for x < π/2: three evenly spaced frames break it; a repeated frame never does.
    assert triangle_fraction(cosine, np.array([[0, 1, 2], [3, 5, 7], [4, 4, 9], [2, 6, 6]])) == 0.5
    a, b = np.triu_indices(12, 1)
    x, y = 1 - np.cos(step * (b - a)), (b - a).astype(float)
    by_hand = ((x - x.mean()) * (y - y.mean())).sum() / np.sqrt(
        ((x - x.mean()) ** 2).sum() * ((y - y.mean()) ** 2).sum()
    )
    rho = correlations(x, y)
    assert rho["pearson"] == pytest.approx(by_hand, abs=1e-4) and rho["pearson"] < 1
    assert rho["spearman"] == 1.0  # 1 − cos(step · dt) grows with dt up to π


def test_euclidean_k_is_one_on_random_embeddings_and_a_representation_matches_itself():
    rng = np.random.default_rng(0)
    z = rng.standard_normal((40, 32)).astype(np.float32)
    cosine, euclid = distance_matrices(z)
    triplets = rng.integers(0, 40, (20_000, 3))
    assert triangle_fraction(euclid, triplets) == 1.0
    assert triangle_fraction(euclid, np.sort(triplets, axis=1)) == 1.0
    assert correlations(cosine.ravel(), cosine.ravel()) == {"pearson": 1.0, "spearman": 1.0}
    assert correlations(np.ones(5), np.arange(5)) == {"pearson": None, "spearman": None}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Tiny demos and pairs (the real stages) and untrained tiny encoders of both kinds, both grid sizes."""
    root = tmp_path_factory.mktemp("analysis")
    ds = DatasetParams(grid_size=8, mazes=30, min_rooms=1, max_rooms=2, seed=5)
    write_demos(root, "demos", ds)
    pairs = PairsParams(sizes=SplitSizes(train=1200, val=300, test=300), shard_rows=1000, seed=1)
    run_pairs(ds, pairs, root / "demos/frames.parquet", root / "pairs", root / "pairs.json")
    files = {
        (k, s): write_encoder(root / f"{k}{s}.pt", k, s, d)
        for k, s, d in (("tdc", 8, 8), ("vae", 8, 4), ("tdc", 16, 8))
    }
    return ds, root, files


def analyse(world, out, tdc=None, vae=None, params=TINY):
    ds, root, files = world
    tdc, vae = tdc or files["tdc", 8], vae or files["vae", 8]
    return run_analysis(ds, params, root / "demos", root / "pairs", {"tdc": tdc, "vae": vae}, out)


def test_a_tiny_run_writes_every_figure_and_repeats_itself(world, tmp_path):
    m = analyse(world, tmp_path / "a")
    assert {p.name for p in (tmp_path / "a").iterdir()} == {
        "metrics.json", "distance_vs_time.tsv", "distance_vs_time.png", "pca.png",
    }  # fmt: skip
    for split in ("test", "train"):
        s = m[split]
        assert s["mazes"] == 3
        assert set(s["k"]) == set(REPRESENTATIONS) == {"tdc", "vae", "raw", "tdc_centred", "vae_centred", "raw_centred"}
        for kind in REPRESENTATIONS:
            assert s["k"][kind]["euclidean"] == 1.0 and 0 < s["k"][kind]["cosine"] <= 1
            for pair_set in ("pair_task", "within_maze"):
                assert -1 <= s["rho"][pair_set][kind]["pearson_dt"] <= 1
        assert s["rho"]["within_maze"]["bfs_equals_dt"]  # the expert's video is action-optimal
        assert s["rho"]["within_maze"]["same_maze_pairs"] == TINY.pairs
    assert m["test"]["rho"]["pair_task"]["pairs"] == 300 and m["test"]["rho"]["pair_task"]["max_dt"] <= 10
    assert m["paper_table2"] == {"k": 1.0, "rho_emb": 0.739, "rho_raw": 0.314}
    sep = m["state_separation"]
    assert sep["mazes"] == 3 and sep["states"] > 0 and set(sep) == {"mazes", "states", "tdc", "vae"}
    assert sep["tdc"]["closest_states"] >= 0 and sep["vae"]["consecutive_median"] > 0
    analyse(world, tmp_path / "b")
    # Centring changes what the cosine sees (the paper's code centres φ): not the same figures.
    assert m["test"]["rho"]["within_maze"]["tdc"] != m["test"]["rho"]["within_maze"]["tdc_centred"]
    for name in ("metrics.json", "distance_vs_time.tsv", "distance_vs_time.png", "pca.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert json.loads((tmp_path / "a/metrics.json").read_text()) == m


def test_maze_states_are_every_pose_on_the_floor_and_every_video_frame_once(world):
    _, root, _ = world
    frames = read_frames(root / "demos/frames.parquet")
    first = read_mazes(root / "demos/mazes.parquet").first_frame.to_numpy()
    video = frames.obs[first[2] : first[3]]
    states, rows = maze_states(video[0], video)
    assert (states[rows] == video).all()  # each video frame's row among the states
    flat = states.reshape(len(states), -1)
    assert len(np.unique(flat, axis=0)) == len(states)  # distinct
    assert {v.tobytes() for v in video} <= {s.tobytes() for s in states}
    assert ((states[..., 0] == OBJ_AGENT).sum(axis=(1, 2)) == 1).all()
    floor = ((video[0][..., 0] == OBJ_EMPTY) | (video[0][..., 0] == OBJ_GOAL)).sum() + 1  # and the start cell
    on_floor = {s.tobytes() for s in states} - {v.tobytes() for v in video}
    assert 4 * floor - len(video) <= len(on_floor) < 4 * floor  # the video's frames with doors shut are among them


def test_state_separation_finds_states_an_encoder_confuses(world):
    _, root, _ = world
    frames = read_frames(root / "demos/frames.parquet")
    first = read_mazes(root / "demos/mazes.parquet").first_frame.to_numpy()
    lengths = np.diff(np.append(first, len(frames)))
    pixels = lambda obs: obs.reshape(len(obs), -1).astype(np.float32)  # noqa: E731
    blind = lambda obs: pixels(obs[..., :2])  # noqa: E731  (no direction channel: the turned twins coincide)
    sep = state_separation(frames, first, lengths, np.array([0, 4]), {"pixels": pixels, "blind": blind})
    assert sep["mazes"] == 2 and sep["states"] > 8
    assert sep["pixels"]["closest_states"] == 1.0  # a quarter turn: one direction code apart
    assert sep["blind"]["closest_states"] == 0.0
    assert sep["pixels"]["consecutive_median"] > 0


def test_a_missing_wrong_size_or_wrong_kind_encoder_is_named(world, tmp_path):
    _, root, files = world
    with pytest.raises(EncoderFileError, match="nowhere.pt: no encoder file"):
        analyse(world, tmp_path / "x", tdc=root / "nowhere.pt")
    with pytest.raises(EncoderFileError, match="tdc16.pt: encoder for 16x16 grids, the dataset's mazes are 8x8"):
        analyse(world, tmp_path / "x", tdc=files["tdc", 16])
    with pytest.raises(EncoderFileError, match="tdc8.pt: a tdc encoder, expected the vae encoder"):
        analyse(world, tmp_path / "x", vae=files["tdc", 8])
    assert not (tmp_path / "x").exists()
