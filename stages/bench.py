"""Benchmarks: `python -m stages.bench <name> [--repeats N]`.

Each benchmark prints its figures and the median over repeats (this machine
is noisy). Long runs belong here, not in the test suite.

    demos   mazes per second of the demos stage (plan + minigrid replay), per grid size
    pairs   seconds to sample, label (oracle) and write 700k pairs of a 16×16 ×10 000 video
"""

from __future__ import annotations

import argparse
import statistics
import time

import stages  # noqa: F401


def bench_demos(repeats: int, mazes: int, workers: int) -> None:
    from stages.demos import generate_demos
    from stages.expert import MazeSolver
    from stages.params import DatasetParams, DemosParams

    MazeSolver.warm_up()
    worlds = {8: (1, 2), 16: (3, 6)}
    for size, (lo, hi) in worlds.items():
        rates = []
        for r in range(repeats):
            dataset = DatasetParams(grid_size=size, mazes=mazes, min_rooms=lo, max_rooms=hi, seed=100 + r)
            t = time.perf_counter()
            generate_demos(dataset, DemosParams(), workers=workers)
            rates.append(mazes / (time.perf_counter() - t))
        print(
            f"demos {size}x{size}: {statistics.median(rates):8.1f} mazes/s median of {repeats} "
            f"({', '.join(f'{x:.1f}' for x in rates)}), {workers} worker(s), {mazes} mazes each"
        )


def bench_pairs(repeats: int, dataset_name: str = "maze16_10k") -> None:
    import tempfile
    from pathlib import Path

    from stages.params import load_params
    from stages.pairs import run_pairs

    params = load_params()
    frames = Path("data/demos") / dataset_name / "frames.parquet"
    if not frames.exists():
        raise SystemExit(f"{frames} missing: run `dvc repro demos@{dataset_name}` first")
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            run_pairs(params.dataset(dataset_name), params.pairs, frames, Path(tmp) / "pairs", Path(tmp) / "r.json")
            times.append(time.perf_counter() - t)
    n = params.pairs.sizes.train + params.pairs.sizes.val + params.pairs.sizes.test
    print(
        f"pairs {dataset_name}: {statistics.median(times):.1f} s median of {repeats} for {n} pairs "
        f"({', '.join(f'{x:.1f}' for x in times)}), oracle included"
    )


BENCHMARKS = {"demos": bench_demos, "pairs": bench_pairs}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", choices=sorted(BENCHMARKS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--mazes", type=int, default=1000, help="demos: mazes per run")
    parser.add_argument("--workers", type=int, default=2, help="demos: processes")
    args = parser.parse_args(argv)
    if args.name == "demos":
        bench_demos(args.repeats, args.mazes, args.workers)
    elif args.name == "pairs":
        bench_pairs(args.repeats)


if __name__ == "__main__":
    main()
