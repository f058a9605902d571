"""Stage `demos`: the expert's demonstration video of one dataset.

For each maze i of the dataset: reset the minigrid reference environment with
the maze's seed, plan with the BFS expert (after an optional random prefix),
replay the plan in the environment and record every observation. A replay that
does not end on the goal is an error: no failed demo is ever kept.

    python -m stages.demos maze16_10k            # what `dvc repro` runs

Writes `data/demos/<dataset>/{mazes.parquet, frames.parquet, demos.mcap}`
(schemas: stages/records.py) and `reports/demos/<dataset>.json`.
"""

from __future__ import annotations

import multiprocessing
import os
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
from tqdm import tqdm

import stages  # noqa: F401  (registers the environments)
from stages.atomic import atomic_dir, write_json
from stages.errors import run_cli
from stages.expert import MazeSolver
from stages.params import DatasetParams, DemosParams, load_params, stage_parser
from stages.paths import DatasetPaths
from stages.records import Frames, write_frames, write_mazes, write_mcap
from stages.world import env_id
from stages.world.render import png, render_frames

MAZES_PER_CHUNK = 100  # mazes a worker process handles per call


class DemoError(RuntimeError):
    """The expert's plan, replayed in minigrid, did not reach the goal."""


@dataclass
class MazeDemo:
    row: dict  # one row of mazes.parquet, less maze_id and first_frame
    obs: np.ndarray  # uint8[T + 1, W, W, 3]
    actions: np.ndarray  # int8[T]


def demonstrate(env: gymnasium.Env, maze_seed: int, expert_rng: np.random.Generator, random_prefix: int) -> MazeDemo:
    """One maze's demo: plan, replay in `env` (the minigrid reference), record."""
    obs, _ = env.reset(seed=maze_seed)
    base = env.unwrapped
    layout = base.layout
    solver = MazeSolver(layout)
    prefix, (pos, direction, open_mask) = solver.random_prefix(
        expert_rng, layout.start_pos, layout.start_dir, random_prefix
    )
    plan = solver.plan(expert_rng, pos, direction, open_mask)
    actions = prefix + plan
    observations = [obs]
    terminated = truncated = False
    for step, action in enumerate(actions):
        if terminated or truncated:
            raise DemoError(f"maze seed {maze_seed}: episode ended after {step} of {len(actions)} actions")
        obs, _, terminated, truncated, _ = env.step(action)
        observations.append(obs)
    if not terminated or tuple(base.agent_pos) != layout.goal_pos:
        raise DemoError(
            f"maze seed {maze_seed}: the expert's plan ended at {tuple(base.agent_pos)}, "
            f"not on the goal {layout.goal_pos}"
        )
    row = dict(
        seed=maze_seed,
        env_id=env.spec.id if env.spec else "",
        grid_size=layout.size,
        min_rooms=base.min_rooms,
        max_rooms=base.max_rooms,
        rooms=len(layout.rooms),
        start_x=layout.start_pos[0],
        start_y=layout.start_pos[1],
        start_dir=layout.start_dir,
        goal_x=layout.goal_pos[0],
        goal_y=layout.goal_pos[1],
        prefix_length=len(prefix),
        expert_length=len(plan),
    )
    return MazeDemo(row, np.stack(observations), np.array(actions, dtype=np.int8))


def _make_env(dataset: DatasetParams) -> gymnasium.Env:
    return gymnasium.make(env_id(dataset.grid_size), min_rooms=dataset.min_rooms, max_rooms=dataset.max_rooms)


def _demonstrate_range(args) -> list[MazeDemo]:
    dataset, demos, start, stop = args
    env = _make_env(dataset)
    return [
        demonstrate(env, dataset.maze_seed(i), np.random.default_rng([dataset.seed, i]), demos.random_prefix)
        for i in range(start, stop)
    ]


def generate_demos(
    dataset: DatasetParams, demos: DemosParams, workers: int = 1, progress: bool = False
) -> list[MazeDemo]:
    """Demos of mazes 0 … dataset.mazes − 1, in order. Output does not depend on `workers`."""
    chunks = [
        (dataset, demos, s, min(s + MAZES_PER_CHUNK, dataset.mazes)) for s in range(0, dataset.mazes, MAZES_PER_CHUNK)
    ]
    bar = tqdm(total=dataset.mazes, desc="demos", unit="maze", disable=not progress)
    result: list[MazeDemo] = []
    if workers <= 1 or len(chunks) == 1:
        for t in chunks:
            result += _demonstrate_range(t)
            bar.update(t[3] - t[2])
    else:
        MazeSolver.warm_up()  # compile once here; the forked workers inherit it
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            for t, demos_of_t in zip(chunks, pool.imap(_demonstrate_range, chunks)):
                result += demos_of_t
                bar.update(t[3] - t[2])
    bar.close()
    return result


def assemble(demos: list[MazeDemo]) -> tuple[dict[str, list], Frames]:
    """Flatten per-maze demos into the mazes table and the video."""
    rows: dict[str, list] = {}
    lengths = [len(d.obs) for d in demos]
    first = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    for maze_id, d in enumerate(demos):
        for k, v in {"maze_id": maze_id, **d.row, "first_frame": int(first[maze_id])}.items():
            rows.setdefault(k, []).append(v)
    maze_id = np.repeat(np.arange(len(demos), dtype=np.int32), lengths)
    frames = Frames(
        index=np.arange(sum(lengths), dtype=np.int64),
        maze_id=maze_id,
        t=(np.arange(sum(lengths)) - first[maze_id]).astype(np.int32),
        obs=np.concatenate([d.obs for d in demos]),
        action=np.concatenate([np.append(d.actions, np.int8(-1)) for d in demos]).astype(np.int8),
    )
    return rows, frames


def frame_images(frames: Frames, demos: DemosParams) -> dict[int, bytes]:
    """PNG renders of the frames of the first `demos.image_mazes` mazes, by frame index."""
    n = int(np.searchsorted(frames.maze_id, demos.image_mazes))
    pictures = render_frames(frames.obs[:n], demos.image_tile_px)
    return {int(frames.index[i]): png(pictures[i]) for i in range(n)}


def summarize(rows: dict[str, list], frames: Frames, out_dir: Path) -> dict:
    lengths = np.array(rows["expert_length"])
    return {
        "mazes": len(lengths),
        "frames": len(frames),
        "expert_length": {
            "mean": round(float(lengths.mean()), 4),
            "min": int(lengths.min()),
            "max": int(lengths.max()),
        },
        "rooms": {str(r): int(n) for r, n in zip(*np.unique(rows["rooms"], return_counts=True))},
        "mcap_mb": round((out_dir / "demos.mcap").stat().st_size / 2**20, 2),
    }


def run_demos(
    dataset: DatasetParams,
    demos: DemosParams,
    out_dir: Path,
    report_path: Path,
    workers: int = 1,
    progress: bool = False,
) -> dict:
    """The whole stage for one dataset; returns the summary written to `report_path`."""
    results = generate_demos(dataset, demos, workers, progress)
    rows, frames = assemble(results)
    images = frame_images(frames, demos)
    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        write_mazes(tmp / "mazes.parquet", rows)
        write_frames(tmp / "frames.parquet", frames)
        with tqdm(total=len(frames), desc="mcap", unit="frame", disable=not progress) as bar:
            write_mcap(tmp / "demos.mcap", frames, images, bar)
    summary = summarize(rows, frames, out_dir)
    write_json(report_path, summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = stage_parser(__doc__)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (output is the same)")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    dataset = params.dataset(args.dataset)
    paths = DatasetPaths(args.dataset)
    summary = run_demos(
        dataset,
        params.demos,
        paths.demos,
        paths.demos_report,
        workers=args.workers,
        progress=True,
    )
    print(
        f"{args.dataset}: {summary['mazes']} mazes, {summary['frames']} frames, "
        f"expert length {summary['expert_length']}"
    )


if __name__ == "__main__":
    run_cli(main)
