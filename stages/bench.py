"""Benchmarks: `python -m stages.bench <name> [--repeats N]`.

Each benchmark prints its figures and the median over repeats (this machine
is noisy). Long runs belong here, not in the test suite.

    demos   mazes per second of the demos stage (plan + minigrid replay), per grid size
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


BENCHMARKS = {"demos": bench_demos}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", choices=sorted(BENCHMARKS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--mazes", type=int, default=1000, help="demos: mazes per run")
    parser.add_argument("--workers", type=int, default=2, help="demos: processes")
    args = parser.parse_args(argv)
    if args.name == "demos":
        bench_demos(args.repeats, args.mazes, args.workers)


if __name__ == "__main__":
    main()
