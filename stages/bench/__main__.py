"""`python -m stages.bench <name>`: the command line of the benchmarks (stages/bench/__init__.py)."""

from __future__ import annotations

import argparse
import os

from stages.bench import __doc__ as DOC
from stages.errors import run_cli

BENCHMARKS = ("demos", "pairs", "env", "encoder", "ppo")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m stages.bench", description=DOC, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("name", choices=sorted(BENCHMARKS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--mazes", type=int, default=1000, help="demos: mazes per run")
    parser.add_argument("--workers", type=int, default=2, help="demos: processes")
    parser.add_argument("--steps", type=int, default=20, help="encoder: training steps (batch 128) per repeat")
    parser.add_argument("--accuracy-steps", type=int, default=0, help="encoder: then train both N steps, compare")
    parser.add_argument("--threads", type=int, default=0, help="encoder: torch threads (0: one per core)")
    parser.add_argument("--params", default="params.yaml", help="ppo: the params file whose agent is measured")
    args = parser.parse_args(argv)
    if args.name == "encoder":
        # Before torch loads OpenMP, as the tdc/vae stages' dvc.yaml commands do: waiting threads
        # spin instead of sleeping, which the many small ops of a training step reward (README, Speed).
        os.environ.setdefault("OMP_WAIT_POLICY", "ACTIVE")
        from stages.bench.encoder import bench_encoder

        bench_encoder(args.repeats, args.steps, args.accuracy_steps, args.threads)
    elif args.name == "ppo":
        from stages.bench.ppo import bench_ppo

        bench_ppo(args.repeats, params_path=args.params)
    else:
        from stages.bench import world

        if args.name == "demos":
            world.bench_demos(args.repeats, args.mazes, args.workers)
        elif args.name == "pairs":
            world.bench_pairs(args.repeats)
        else:
            world.bench_env(args.repeats)


if __name__ == "__main__":
    run_cli(main)
