"""Stage `analysis`: is distance in an embedding a measure of temporal distance? (the paper's §5.1, Table 2)

For three representations of a frame (the TDC embedding φ, the VAE's latent mean, and the raw
observation: the W·W·3 encoded grid as a float vector), on `mazes` mazes drawn from the test split
(never trained on) and, to show the gap, from the train split:

- k: the fraction of triplets of frames of one maze whose distances obey the triangle inequality
  d(a, c) ≤ d(a, b) + d(b, c); `triplets_per_maze` triplets a maze (three frames drawn uniformly,
  put in time order a ≤ b ≤ c, so the tested side spans the other two). For the cosine distance
  1 − cos (not a metric, so k < 1 can happen: the paper's k), also with the three frames in the
  order drawn (`cosine_any_order`: the paper does not say which), and for the Euclidean distance
  (a metric: k = 1 checks the computation).
- ρ: the Pearson (and Spearman) correlation of the cosine distance with the time difference b − a
  (the paper's ρ_emb,bfs and ρ_raw,bfs), on two pair sets. `pair_task`: the pairs stage's own
  pairs (test: the whole test split, differences up to 10 in uniform buckets, cross-maze pairs
  included: the paper's setting; train: the train pairs of the drawn train mazes). `within_maze`:
  `pairs` pairs of frames of one drawn maze at any difference, beyond what the TDC was trained
  on. On each set's same-maze pairs also against the expert's BFS distance between the two
  states (the ground truth "bfs" names; on the action-optimal video it equals b − a).
- Both on each representation as it is and `<kind>_centred`: less its mean over the split's
  drawn mazes' frames before the cosine, as the paper's public embedding network mean-centres
  and L2-normalises φ (normalising alone leaves the cosine unchanged; centring does not).
- `state_separation`: on the drawn test mazes, each encoder's smallest Euclidean distance between
  two different states of one maze, against which the agent's checkpoint threshold τ reads: below
  it, a checkpoint pays in its own state alone.

    python -m stages.analysis maze16_10k          # what `dvc repro` runs

Writes `reports/analysis/<dataset>/`: metrics.json; distance_vs_time.tsv and .png (within-maze
cosine distance against time difference, mean ± std per difference, test mazes, raw and centred);
pca.png (a 2-D PCA of the TDC embeddings of a few test mazes' frames, each maze's trajectory a
line, its points coloured from its start to its goal).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from stages import paper
from stages.atomic import atomic_path, write_json
from stages.encoders import Encoder, load_encoder
from stages.encoders.kinds import KINDS
from stages.errors import run_cli
from stages.expert.oracle import FrameFacts, maze_facts, within_maze_distance
from stages.params import AnalysisParams, DatasetParams, load_params, stage_parser
from stages.paths import DatasetPaths
from stages.plots import BLUE, GREEN, ORANGE, Panel, Series, line_panels, trajectories_png
from stages.records import Frames, read_frames, read_mazes, read_pairs
from stages.world.maze import OBJ_AGENT, OBJ_EMPTY, walkable, with_agent

BASE = (*KINDS, "raw")  # every encoder's embedding, and the frame's own pixels
CENTRED = "_centred"
REPRESENTATIONS = (*BASE, *(kind + CENTRED for kind in BASE))  # each as it is, and less its mean


def unit_rows(z: np.ndarray) -> np.ndarray:
    """Rows scaled to length 1 (float64; a zero row stays zero)."""
    z = np.asarray(z, dtype=np.float64)
    norm = np.linalg.norm(z, axis=1, keepdims=True)
    return z / np.where(norm > 0, norm, 1.0)


def distance_matrices(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cosine, Euclidean) distances between all rows of z, float64[L, L], zero diagonals."""
    u = unit_rows(z)
    cosine = 1.0 - u @ u.T
    np.fill_diagonal(cosine, 0.0)
    z = np.asarray(z, dtype=np.float64)
    euclid = np.sqrt(((z[:, None, :] - z[None, :, :]) ** 2).sum(-1))
    return cosine, euclid


def triangle_fraction(d: np.ndarray, triplets: np.ndarray) -> float:
    """Fraction of triplets (a, b, c) (rows of int[T, 3]) with d[a, c] ≤ d[a, b] + d[b, c].
    A float64 rounding margin (1e-12 relative) keeps exact equalities (a = b, collinear points) in."""
    a, b, c = triplets.T
    rhs = d[a, b] + d[b, c]
    return float(np.mean(d[a, c] <= rhs + 1e-12 * np.maximum(rhs, 1.0)))


def correlations(distance: np.ndarray, truth: np.ndarray) -> dict:
    """Pearson and Spearman correlation of a distance with a ground truth (None where one is constant)."""
    x, y = np.asarray(distance, np.float64), np.asarray(truth, np.float64)
    if len(x) < 2 or x.std() == 0 or y.std() == 0:
        return {"pearson": None, "spearman": None}
    rank = lambda v: pd.Series(v).rank(method="average").to_numpy()  # noqa: E731
    return {
        "pearson": round(float(np.corrcoef(x, y)[0, 1]), 4),
        "spearman": round(float(np.corrcoef(rank(x), rank(y))[0, 1]), 4),
    }


class Embedded:
    """Each representation of a set of frames, computed once; rows looked up by frame index. The
    centred ones are less their mean over the frames `centre_on`."""

    def __init__(self, frames: Frames, index: np.ndarray, encoders: dict[str, Encoder], centre_on: np.ndarray):
        self.index = np.unique(index)
        obs = frames.obs[self.index]
        self.z = {kind: enc(obs) for kind, enc in encoders.items()}
        self.z["raw"] = obs.reshape(len(obs), -1).astype(np.float32)
        centre_rows = np.searchsorted(self.index, np.unique(centre_on))
        for kind in BASE:
            z = self.z[kind].astype(np.float64)
            self.z[kind + CENTRED] = z - z[centre_rows].mean(axis=0)
        self.unit = {kind: unit_rows(z) for kind, z in self.z.items()}

    def rows(self, kind: str, frames: np.ndarray, unit: bool = False) -> np.ndarray:
        table = self.unit[kind] if unit else self.z[kind]
        return table[np.searchsorted(self.index, frames)]

    def cosine(self, kind: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return 1.0 - (self.rows(kind, a, True) * self.rows(kind, b, True)).sum(1)


def bfs_distances(frames: Frames, first_frame: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The expert's shortest-path distance from frame a's state to frame b's (same maze, a ≤ b)."""
    mazes = np.unique(frames.maze_id[a])
    state = np.zeros(len(frames), np.int64)
    to_goal = np.zeros(len(frames), np.int32)
    bounds = np.append(first_frame, len(frames))
    for m in mazes:  # one backward BFS a maze: only the mazes these pairs touch
        lo, hi = bounds[m], bounds[m + 1]
        state[lo:hi], to_goal[lo:hi], _ = maze_facts(frames.obs[lo:hi], cap=0)
    return within_maze_distance(frames, FrameFacts(state, to_goal, to_goal), first_frame, a, b)


def pair_set_figures(emb: Embedded, frames: Frames, first_frame: np.ndarray, a: np.ndarray, b: np.ndarray) -> dict:
    """ρ of each representation's cosine distance with b − a (all pairs) and with the BFS distance (same-maze pairs)."""
    same = frames.maze_id[a] == frames.maze_id[b]
    bfs = bfs_distances(frames, first_frame, a[same], b[same])
    out = {"pairs": len(a), "same_maze_pairs": int(same.sum()), "max_dt": int((b - a).max())}
    for kind in REPRESENTATIONS:
        d = emb.cosine(kind, a, b)
        vs_dt, vs_bfs = correlations(d, b - a), correlations(d[same], bfs)
        out[kind] = {"pearson_dt": vs_dt["pearson"], "spearman_dt": vs_dt["spearman"],
                     "pearson_bfs": vs_bfs["pearson"], "spearman_bfs": vs_bfs["spearman"]}  # fmt: skip
    out["bfs_equals_dt"] = bool(np.array_equal(bfs, (b - a)[same]))
    return out


def maze_states(start: np.ndarray, video: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct frames of one maze that an agent can show: on each floor or goal cell facing any
    way with the doors as at the start (`start`, its first frame), and each frame of its video; and
    each video frame's row among them, so that the video's steps need no second embedding."""
    floor = start.copy()
    floor[floor[..., 0] == OBJ_AGENT] = (OBJ_EMPTY, 0, 0)
    cells = np.argwhere(walkable(floor))
    states = np.concatenate([with_agent(floor, cells), video])
    unique, row = np.unique(states.reshape(len(states), -1), axis=0, return_inverse=True)
    return unique.reshape(-1, *states.shape[1:]), row.reshape(-1)[len(states) - len(video) :]


def state_separation(frames: Frames, first_frame: np.ndarray, lengths: np.ndarray, mazes: np.ndarray, encoders) -> dict:
    """Does a checkpoint reward at τ tell states apart? Per encoder, the smallest Euclidean distance
    between the embeddings of two different states of one maze (`maze_states`), and the median
    distance between consecutive frames for scale. With τ below the smallest, the reward pays a
    checkpoint's exact state alone, whichever the encoder."""
    videos = [frames.obs[first_frame[m] : first_frame[m] + lengths[m]] for m in mazes]
    states, video_rows = zip(*(maze_states(v[0], v) for v in videos))
    out = {"mazes": len(mazes), "states": int(sum(len(s) for s in states))}
    for kind, encoder in encoders.items():
        z = np.split(encoder(np.concatenate(states)).astype(np.float64), np.cumsum([len(s) for s in states])[:-1])
        closest = np.inf
        for zs in z:
            zs = torch.from_numpy(zs)
            d = torch.cdist(zs, zs, compute_mode="donot_use_mm_for_euclid_dist")  # exact, not via the Gram matrix
            closest = min(closest, float(d.fill_diagonal_(float("inf")).min()))
        steps = [np.linalg.norm(np.diff(zs[rows], axis=0), axis=1) for zs, rows in zip(z, video_rows)]
        out[kind] = {
            "closest_states": float(f"{closest:.6g}"),
            "consecutive_median": float(f"{np.median(np.concatenate(steps)):.6g}"),
        }
    return out


def analyse_split(
    frames: Frames, first_frame: np.ndarray, lengths: np.ndarray, mazes: np.ndarray, task_pairs, encoders,
    params: AnalysisParams, rng: np.random.Generator,
) -> tuple[dict, Embedded, np.ndarray, np.ndarray]:  # fmt: skip
    """One split's figures; also its embeddings and the within-maze pairs (for the plots)."""
    # Within-maze pairs at any difference: a drawn maze, then two of its frames in time order.
    m = rng.choice(mazes, params.pairs)
    ab = np.sort(rng.integers(0, lengths[m][:, None], (params.pairs, 2)), axis=1)
    a_in, b_in = first_frame[m] + ab[:, 0], first_frame[m] + ab[:, 1]
    a_task, b_task = task_pairs
    maze_frames = np.concatenate([np.arange(first_frame[i], first_frame[i] + lengths[i]) for i in mazes])
    emb = Embedded(frames, np.concatenate([maze_frames, a_in, b_in, a_task, b_task]), encoders, maze_frames)

    k = {kind: {"cosine": [], "euclidean": [], "cosine_any_order": []} for kind in REPRESENTATIONS}
    for i in mazes:
        f = np.arange(first_frame[i], first_frame[i] + lengths[i])
        drawn = rng.integers(0, len(f), (params.triplets_per_maze, 3))
        triplets = np.sort(drawn, axis=1)
        for kind in REPRESENTATIONS:
            cosine, euclid = distance_matrices(emb.rows(kind, f))
            k[kind]["cosine"].append(triangle_fraction(cosine, triplets))
            k[kind]["euclidean"].append(triangle_fraction(euclid, triplets))
            k[kind]["cosine_any_order"].append(triangle_fraction(cosine, drawn))
    figures = {
        "mazes": len(mazes),
        "k": {kind: {d: round(float(np.mean(v)), 6) for d, v in ks.items()} for kind, ks in k.items()},
        "rho": {
            "pair_task": pair_set_figures(emb, frames, first_frame, a_task, b_task),
            "within_maze": pair_set_figures(emb, frames, first_frame, a_in, b_in),
        },
    }
    return figures, emb, a_in, b_in


def run_analysis(
    dataset: DatasetParams,
    params: AnalysisParams,
    demos_dir: Path,
    pairs_dir: Path,
    encoder_paths: dict[str, Path],
    report_dir: Path,
    progress: bool = False,
) -> dict:
    """The whole stage for one dataset; returns the metrics written to `report_dir/metrics.json`."""
    encoders = {kind: load_encoder(encoder_paths[kind], "cpu", kind, dataset.grid_size) for kind in KINDS}
    frames = read_frames(Path(demos_dir) / "frames.parquet")
    mazes_table = read_mazes(Path(demos_dir) / "mazes.parquet")
    if frames.grid_size != dataset.grid_size:
        raise ValueError(
            f"{demos_dir}: {frames.grid_size}x{frames.grid_size} frames, the dataset is {dataset.grid_size}"
        )
    first_frame = mazes_table.first_frame.to_numpy().astype(np.int64)
    lengths = np.diff(np.append(first_frame, len(frames)))
    rng = np.random.default_rng(params.seed)
    metrics = {"dataset": {"grid_size": dataset.grid_size, "mazes": dataset.mazes}}
    plots = None
    for split in tqdm(("test", "train"), desc="analysis", disable=not progress):
        p = read_pairs(Path(pairs_dir) / split, len(frames))
        pool = np.unique(np.concatenate([p.maze_a, p.maze_b]))  # the split's mazes
        mazes = np.sort(rng.choice(pool, min(params.mazes, len(pool)), replace=False))
        keep = np.ones(len(p), bool) if split == "test" else np.isin(p.maze_a, mazes) & np.isin(p.maze_b, mazes)
        rows = np.flatnonzero(keep)
        if len(rows) > params.pairs:
            rows = np.sort(rng.choice(rows, params.pairs, replace=False))
        figures, emb, a_in, b_in = analyse_split(
            frames, first_frame, lengths, mazes, (p.a[rows], p.b[rows]), encoders, params, rng
        )
        metrics[split] = figures
        if split == "test":
            plots = (emb, a_in, b_in, mazes[: params.pca_mazes])
            metrics["state_separation"] = state_separation(frames, first_frame, lengths, mazes, encoders)
    metrics["paper_table2"] = paper.TABLE2[dataset.grid_size]
    metrics["params"] = params.model_dump()

    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    emb, a_in, b_in, pca_mazes = plots
    table = distance_by_time(emb, a_in, b_in)
    with atomic_path(report_dir / "distance_vs_time.tsv") as tmp:
        table.to_csv(tmp, sep="\t", index=False, float_format="%.6g")
    name = f"{dataset.grid_size}x{dataset.grid_size} x{dataset.mazes}"
    distance_figure(
        report_dir / "distance_vs_time.png", table, metrics, f"Table 2, {name}: test mazes, frames of one maze"
    )
    pca_png(report_dir / "pca.png", emb, first_frame, lengths, pca_mazes, f"{name}: TDC embeddings of test mazes, PCA")
    write_json(report_dir / "metrics.json", metrics)
    return metrics


def distance_by_time(emb: Embedded, a: np.ndarray, b: np.ndarray) -> pd.DataFrame:
    """Per time difference: pairs, and each representation's mean and std of cosine distance."""
    table = pd.DataFrame({"dt": b - a})
    for kind in REPRESENTATIONS:
        table[kind] = emb.cosine(kind, a, b)
    grouped = table.groupby("dt")
    out = grouped.size().rename("pairs").reset_index()
    for kind in REPRESENTATIONS:
        out[f"{kind}_mean"] = grouped[kind].mean().to_numpy()
        out[f"{kind}_std"] = grouped[kind].std(ddof=0).to_numpy()
    return out


#: The paper's Table 2 ρ for each representation it reports.
PAPER_RHO = {"tdc": "rho_emb", "raw": "rho_raw"}


def distance_figure(path: Path, table: pd.DataFrame, metrics: dict, title: str) -> None:
    """Cosine distance against time difference, a panel per representation: as it is (mean ± std) and
    centred (dashed), each labelled with its ρ on these pairs and the paper's."""
    rho = metrics["test"]["rho"]["within_maze"]
    panels = []
    for kind, color in zip(BASE, (BLUE, ORANGE, GREEN)):
        mean, std = table[f"{kind}_mean"], table[f"{kind}_std"]
        paper_rho = metrics["paper_table2"].get(PAPER_RHO.get(kind))
        theirs = f"; the paper's ρ {paper_rho}" if paper_rho is not None else ""
        lines = [
            Series(list(zip(table.dt, mean)), color, list(zip(table.dt, (mean - std).clip(lower=0), mean + std)),
                   f"as it is, mean ± std (ρ {fmt_rho(rho[kind]['pearson_dt'])}{theirs})"),
            Series(list(zip(table.dt, table[f"{kind}{CENTRED}_mean"])), color,
                   label=f"centred (ρ {fmt_rho(rho[kind + CENTRED]['pearson_dt'])})", dashed=True),
        ]  # fmt: skip
        panels.append(Panel(f"{KINDS[kind].label if kind in KINDS else 'raw'} cosine distance", lines))
    line_panels(path, title, panels, "time difference (frames)")


def fmt_rho(v: float | None) -> str:
    return "–" if v is None else f"{v:.3f}"


def pca_png(path: Path, emb: Embedded, first_frame, lengths, mazes, title: str) -> None:
    """The first two principal components of the TDC embeddings of `mazes`' frames; a path per maze."""
    per_maze = [np.arange(first_frame[m], first_frame[m] + lengths[m]) for m in mazes]
    z = emb.rows("tdc", np.concatenate(per_maze)).astype(np.float64)
    z -= z.mean(0)
    _, _, vt = np.linalg.svd(z, full_matrices=False)
    xy = z @ vt[:2].T
    paths = np.split(xy, np.cumsum([len(f) for f in per_maze])[:-1])
    trajectories_png(path, title, paths, "principal component 1", "principal component 2",
                     "time within the maze (0: start, 1: goal)")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    args = stage_parser(__doc__).parse_args(argv)
    params = load_params(args.params)
    paths = DatasetPaths(args.dataset)
    m = run_analysis(
        params.dataset(args.dataset), params.analysis, paths.demos, paths.pairs,
        {kind: paths.encoder(kind) for kind in KINDS}, paths.analysis_reports, progress=True,
    )  # fmt: skip
    t = m["test"]
    print(
        f"{args.dataset} test mazes: k (cosine) tdc {t['k']['tdc']['cosine']}, vae {t['k']['vae']['cosine']}, "
        f"raw {t['k']['raw']['cosine']}; rho (pair task) tdc {t['rho']['pair_task']['tdc']['pearson_dt']}, "
        f"raw {t['rho']['pair_task']['raw']['pearson_dt']}; paper {m['paper_table2']}"
    )


if __name__ == "__main__":
    run_cli(main)
