"""Stage `pairs`: frame pairs of the expert video, labelled by time-difference bucket.

The paper's §4.1 sampling, in its order, vectorised: for each pair draw a bucket
uniformly from `pairs.buckets`, a time difference dt uniformly within it, a
video (each split has one), then uniformly one of the pairs of that video that
are dt frames apart. With `cross_maze: false` only pairs inside one maze count.

`split: maze` (default) gives train, val and test disjoint mazes: each split is a
contiguous block of the video (by `pairs.fractions`), so test accuracy measures
generalisation to unseen mazes and `dt = b − a` holds in video indices. `split:
video` draws all three from the whole video, the paper's single-video setting.

    python -m stages.pairs maze16_10k            # what `dvc repro` runs

Writes `data/pairs/<dataset>/{train,val,test}/part-NNNN.parquet` (columns:
records.PAIR_COLUMNS) and `reports/pairs/<dataset>.json`, with the accuracy of
the dynamics-aware oracle (stages/expert/oracle.py): exact within a maze, the
best rule on two visible facts across mazes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.atomic import atomic_dir, write_json
from stages.errors import run_cli
from stages.expert.oracle import PairOracle
from stages.params import DatasetParams, PairsParams, ParamsError, load_params, stage_parser
from stages.paths import DatasetPaths
from stages.records import SPLITS, Frames, PairSplit, VideoRange, read_frames, split_ranges, write_split


def sample_pairs(
    rng: np.random.Generator, maze_id: np.ndarray, video: VideoRange, n: int, pairs: PairsParams, split: str
) -> PairSplit:
    """n pairs from frames [video.lo, video.hi), by the paper's procedure."""
    ranges = np.array(pairs.bucket_ranges)
    lo, width = ranges[:, 0], ranges[:, 1] - ranges[:, 0] + 1
    # Candidate first frames for every possible dt (at most a few dozen values).
    candidates = {}
    for k, (b_lo, b_hi) in enumerate(pairs.bucket_ranges):
        for dt in range(b_lo, b_hi + 1):
            a = np.arange(video.lo, max(video.hi - dt, video.lo), dtype=np.int64)
            if not pairs.cross_maze:
                a = a[maze_id[a] == maze_id[a + dt]]
            if len(a) == 0:
                longest = video.hi - video.lo
                if not pairs.cross_maze:
                    longest = int(np.bincount(maze_id[video.lo : video.hi]).max())
                raise ParamsError(
                    f"pairs.buckets[{k}] = {pairs.buckets[k]}: no pair of the {split} split is {dt} frames apart "
                    f"(its longest {'video' if pairs.cross_maze else 'maze'} has {longest} frames)"
                )
            candidates[dt] = a
    bucket = rng.integers(len(lo), size=n)
    dt = lo[bucket] + np.floor(rng.random(n) * width[bucket]).astype(np.int64)
    u = rng.random(n)
    a = np.empty(n, dtype=np.int64)
    for value, cand in candidates.items():
        sel = dt == value
        a[sel] = cand[np.floor(u[sel] * len(cand)).astype(np.int64)]
    b = a + dt
    return PairSplit(
        a=a,
        b=b,
        dt=dt.astype(np.int16),
        bucket=bucket.astype(np.int8),
        same_maze=maze_id[a] == maze_id[b],
        maze_a=maze_id[a].astype(np.int32),
        maze_b=maze_id[b].astype(np.int32),
    )


def describe(split: PairSplit, video: VideoRange, pairs: PairsParams, oracle_hit: np.ndarray) -> dict:
    labels = ["-".join(map(str, b)) for b in pairs.buckets]
    hist = np.bincount(split.bucket, minlength=len(labels))
    cross = np.bincount(split.bucket[~split.same_maze], minlength=len(labels))
    same = split.same_maze

    def acc(sel):
        return round(float(oracle_hit[sel].mean()), 4) if sel.any() else None

    return {
        "rows": len(split),
        "mazes": video.maze_hi - video.maze_lo,
        "frames": video.hi - video.lo,
        "distinct_pairs": int(len(np.unique(split.a * (video.hi + 1) + split.b))),
        "buckets": {lab: int(c) for lab, c in zip(labels, hist)},
        "cross_maze_fraction": {lab: round(float(c / max(h, 1)), 4) for lab, c, h in zip(labels, cross, hist)},
        "oracle_accuracy": {"all": acc(np.ones_like(same)), "within_maze": acc(same), "cross_maze": acc(~same)},
    }


def run_pairs(
    dataset: DatasetParams,
    pairs: PairsParams,
    frames_path: Path,
    out_dir: Path,
    report_path: Path,
    progress: bool = False,
) -> dict:
    """The whole stage for one dataset; returns the report written to `report_path`."""
    frames: Frames = read_frames(frames_path)
    first_frame = np.flatnonzero(frames.t == 0)
    ranges = split_ranges(first_frame, len(frames), pairs)
    sampled = {
        s: sample_pairs(
            np.random.default_rng([pairs.seed, dataset.seed, i]),
            frames.maze_id,
            ranges[s],
            getattr(pairs.sizes, s),
            pairs,
            s,
        )
        for i, s in enumerate(SPLITS)
    }
    oracle = PairOracle(frames, first_frame, pairs.bucket_ranges, progress=progress)
    train = sampled["train"]
    oracle.fit(train.a, train.b, train.bucket, train.same_maze)
    report = {
        "split": pairs.split,
        "cross_maze": pairs.cross_maze,
        "buckets": ["-".join(map(str, b)) for b in pairs.buckets],
    }
    for s, split in sampled.items():
        hit = oracle.predict(split.a, split.b, split.same_maze) == split.bucket
        report[s] = describe(split, ranges[s], pairs, hit)
    with atomic_dir(out_dir) as tmp:
        for s, split in sampled.items():
            write_split(tmp / s, split, pairs.shard_rows)
    write_json(report_path, report)
    return report


def main(argv: list[str] | None = None) -> None:
    parser = stage_parser(__doc__)
    args = parser.parse_args(argv)
    params = load_params(args.params)
    dataset, paths = params.dataset(args.dataset), DatasetPaths(args.dataset)
    report = run_pairs(
        dataset,
        params.pairs,
        paths.frames,
        paths.pairs,
        paths.pairs_report,
        progress=True,
    )
    for s in SPLITS:
        r = report[s]
        print(f"{args.dataset} {s}: {r['rows']} pairs over {r['mazes']} mazes, oracle {r['oracle_accuracy']}")


if __name__ == "__main__":
    run_cli(main)
