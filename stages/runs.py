"""An experiment's table: one row per agent run, `reports/experiments/<name>/runs.tsv`, read by the report.

A run folder is any folder under the experiment holding `run.json` ({dataset, reward, variant, seed}),
the agent stage's `agent/metrics.json` (in the older experiments' flat layout, `metrics.json` beside
run.json) and, once evaluated, the evaluate stage's `eval/metrics.json`; `model.zip` beside them is
hashed into the row.

    python -m stages.runs reports/experiments/agent_probes     # (re)writes its runs.tsv and comparison PNGs
    python -m stages.runs reports/experiments/seeds --curves   # and each run's curves.png from its curves.tsv
"""

from __future__ import annotations

import hashlib
import json
import statistics
from collections.abc import Callable
from pathlib import Path

from stages.agent.figure import curves_png
from stages.atomic import atomic_path
from stages.errors import BadFileError, MissingFileError, run_cli
from stages.params import ParamsError, raw_param, read_params_file
from stages.plots import Figure, Series, line_panels, palette

COLUMNS = (
    "dataset", "reward", "variant", "seed", "timesteps", "max_checkpoint_best", "max_checkpoint_final",
    "steps_per_maze_final", "expert_steps_per_maze", "train_mazes_solved", "heldout_solved",
    "heldout_solved_sampled", "steps_per_second", "train_seconds", "model_md5", "encoder_md5", "heldout_steps_ratio",
    "train_max_checkpoint", "train_max_checkpoint_sampled", "heldout_in_training", "timesteps_to_best", "goal_input",
)  # fmt: skip
#: The columns a run's identity is made of; the others are its results.
KEYS = ("dataset", "reward", "variant", "seed")


def _cell(value: str, column: str):
    """A TSV cell: None if empty, text in the name and hash columns, else a number (text if not one)."""
    if not value:
        return None
    if column in KEYS[:3] or column.endswith("_md5"):
        return value
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


def read_tsv(path: Path) -> list[dict] | None:
    """A TSV (curves, runs) as dicts, numbers as numbers and None for empty cells; None if the file is missing."""
    return _parse_tsv(path)[1] if Path(path).exists() else None


def _parse_tsv(path: Path) -> tuple[list[str], list[dict]]:
    head, *lines = Path(path).read_text().splitlines()
    cols = head.split("\t")
    return cols, [{c: _cell(v, c) for c, v in zip(cols, line.split("\t"))} for line in lines]


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise BadFileError(f"{path}: not a readable JSON file ({e})") from None


def from_maze_0(agent: dict) -> bool:
    """Did the run's episodes begin at maze 0 (its agent metrics)? Only then is its training max
    checkpoint Figure 11's figure; under random starts it is an index from wherever an episode began."""
    return agent.get("task", {}).get("start", "first") == "first"


def checkpoints_from_maze_0(agent: dict) -> bool:
    """A run whose max checkpoint is drawn: from maze 0 and paid at checkpoints (sparse never is)."""
    return from_maze_0(agent) and agent.get("reward") != "sparse"


def agent_folder(run_folder: Path) -> Path:
    """Where a run folder keeps its agent's metrics.json and curves.tsv: `agent/`, or the folder itself in
    the flat layout of the experiments from before run folders."""
    if not (run_folder / "agent/metrics.json").exists() and (run_folder / "metrics.json").exists():
        return run_folder
    return run_folder / "agent"


def heldout_in_training(agent: dict, ev: dict | None) -> int | None:
    """1 if the run's training episodes entered a held-out maze (the paper's task trains on the whole video,
    test split included, so an agent that gets far enough has trained on them), 0 if not, None if unknown
    (runs from before `task.furthest_maze`, or not evaluated)."""
    furthest = agent.get("task", {}).get("furthest_maze")
    mazes = (ev or {}).get("heldout_by_length", {}).get("mazes")
    if furthest is None or not mazes:
        return None
    return int(furthest >= min(m["maze"] for m in mazes))


def timesteps_to_best(curves: list[dict] | None, best: int | None) -> int | None:
    """When the training curve first reached the run's best max checkpoint: of two runs level at the best
    (both at the video's end, say), the sooner is ahead in Figure 11. None without a best or a curve that
    reaches it."""
    if best is None:
        return None
    reached = (r["timesteps"] for r in curves or [] if (c := r.get("max_checkpoint")) is not None and c >= best)
    return next(reached, None)


def goal_input(folder: Path) -> str | None:
    """How the run's policy took the checkpoint embedding (`agent.policy.goal_input` of the params.yaml the
    run folder keeps); None for folders of before params.yaml or the option. "none" marks a control whose
    encoder only pays the reward."""
    path = folder / "params.yaml"
    if not path.exists():
        return None
    try:
        raw = read_params_file(path)
    except ParamsError as e:
        raise BadFileError(str(e)) from None
    return raw_param(raw, "agent.policy.goal_input")


def run_row(folder: Path) -> dict:
    """One run folder's row (None where its figure does not exist, e.g. before evaluation)."""
    run = _read(folder / "run.json")
    missing = [k for k in KEYS if k not in run]
    if missing:
        raise BadFileError(f"{folder / 'run.json'}: lacks {missing}")
    agent_metrics = agent_folder(folder) / "metrics.json"
    if not agent_metrics.exists():
        raise MissingFileError(f"{agent_metrics}: no agent metrics in this run folder")
    agent = _read(agent_metrics)
    ev = _read(folder / "eval/metrics.json") if (folder / "eval/metrics.json").exists() else None
    model = folder / "model.zip"
    row = {k: run[k] for k in KEYS}
    figure11 = checkpoints_from_maze_0(agent)  # sparse logs -1: it has no checkpoints, so an empty cell
    curves = read_tsv(agent_metrics.parent / "curves.tsv") if figure11 else None  # read only where a best is timed
    row.update(
        timesteps=agent["timesteps"],
        max_checkpoint_best=agent["best"]["max_checkpoint"] if figure11 else None,
        max_checkpoint_final=agent["final"]["max_checkpoint"] if figure11 else None,
        steps_per_maze_final=agent["final"]["mean_steps_per_maze"],
        expert_steps_per_maze=agent["expert_steps_per_maze"]["first_mazes"],
        train_mazes_solved=ev["train"]["deterministic"]["mazes_solved"] if ev else None,
        heldout_solved=ev["heldout"]["deterministic"]["solved_fraction"] if ev else None,
        heldout_solved_sampled=ev["heldout"]["sampled"]["solved_fraction"]["mean"] if ev else None,
        steps_per_second=agent["timing"]["steps_per_second"],
        train_seconds=agent["timing"]["train_seconds"],
        model_md5=hashlib.md5(model.read_bytes()).hexdigest() if model.exists() else None,
        encoder_md5=run.get("encoder_md5"),
        heldout_steps_ratio=ev["heldout"]["deterministic"]["steps_ratio_to_expert"] if ev else None,
        train_max_checkpoint=ev["train"]["deterministic"]["max_checkpoint"] if ev else None,
        # the mean over the sampled plays: the argmax can loop where the sampled policy walks on
        train_max_checkpoint_sampled=(ev["train"]["sampled"]["max_checkpoint"] or {}).get("mean") if ev else None,
        heldout_in_training=heldout_in_training(agent, ev),
        timesteps_to_best=timesteps_to_best(curves, agent["best"]["max_checkpoint"]),
        goal_input=goal_input(folder),
    )
    return row


def collect(experiment: Path) -> list[dict]:
    """Every run folder's row, in (dataset, reward, variant, seed) order."""
    rows = [run_row(p.parent) for p in sorted(Path(experiment).rglob("run.json"))]
    if not rows:
        raise MissingFileError(f"{experiment}: no run folder (a folder with run.json) under it")
    return sorted(rows, key=lambda r: tuple(str(r[k]) for k in KEYS))


def write_runs(experiment: Path) -> Path:
    """(Re)write `experiment/runs.tsv`; an empty cell where a figure does not exist."""
    cell = lambda v: "" if v is None else str(v)  # noqa: E731
    lines = ["\t".join(COLUMNS)] + ["\t".join(cell(r[c]) for c in COLUMNS) for r in collect(experiment)]
    path = Path(experiment) / "runs.tsv"
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path


def read_runs(path: Path) -> list[dict]:
    """runs.tsv as dicts (`read_tsv`), checked to be a runs table."""
    if not Path(path).exists():
        raise MissingFileError(f"{path}: no runs table")
    cols, rows = _parse_tsv(path)
    if tuple(cols[: len(KEYS)]) != KEYS:
        raise BadFileError(f"{path}: a runs table starts with the columns {list(KEYS)}, got {cols[:4]}")
    return rows


def summarise(rows: list[dict], column: str) -> dict[tuple, tuple[float, float, int]]:
    """(dataset, reward, variant) → (mean, std, runs) of `column` over its seeds (std 0 for one run)."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        if r.get(column) is not None:
            groups.setdefault((r["dataset"], r["reward"], r["variant"]), []).append(float(r[column]))
    return {k: (statistics.mean(v), statistics.stdev(v) if len(v) > 1 else 0.0, len(v)) for k, v in groups.items()}


def curve_over_seeds(
    experiment: Path, column: str, keep: Callable[[dict], bool] | None = None
) -> dict[tuple, list[tuple[int, float, float, float]]]:
    """(dataset, reward, variant) → [(timesteps, mean, min, max)] of a `curves.tsv` column over that
    variant's runs (its seeds; those whose agent metrics `keep` accepts), at the timesteps where every
    one of them logged it."""
    by_variant: dict[tuple, list[dict[int, float]]] = {}
    for p in sorted(Path(experiment).rglob("run.json")):
        agent = agent_folder(p.parent)
        if keep is not None and not keep(_read(agent / "metrics.json")):
            continue
        run, curves = _read(p), read_tsv(agent / "curves.tsv") or []
        points = {r["timesteps"]: float(r[column]) for r in curves if r.get(column) is not None}
        by_variant.setdefault((run["dataset"], run["reward"], run["variant"]), []).append(points)
    out = {}
    for key, runs in by_variant.items():
        common = sorted(set.intersection(*(set(r) for r in runs)))
        if common:
            out[key] = [(t, statistics.mean(v := [r[t] for r in runs]), min(v), max(v)) for t in common]
    return out


def heldout_by_length(experiment: Path) -> dict[str, dict[tuple, list[tuple[int, int, float, int]]]]:
    """dataset → (dataset, reward, variant) → [(fewest, most expert actions, mean solved, mazes)] per quartile
    of the held-out mazes by the expert's length (the evaluate stage's `heldout_by_length`, deterministic),
    the mean over the variant's evaluated runs; every run of a dataset must have played the same test-split
    mazes (BadFileError if not: one table heads them)."""
    groups: dict[tuple, list[list[dict]]] = {}
    for p in sorted(Path(experiment).rglob("run.json")):
        evaluated = p.parent / "eval/metrics.json"
        quartiles = _read(evaluated).get("heldout_by_length", {}).get("by_quartile") if evaluated.exists() else None
        if quartiles:
            run = _read(p)
            groups.setdefault((run["dataset"], run["reward"], run["variant"]), []).append(quartiles)
    out: dict[str, dict] = {}
    first: dict[str, list] = {}  # each dataset's quartiles, as its first run has them
    for key, runs in sorted(groups.items()):
        for r in runs:
            own = [(*q["expert_actions"], q["mazes"]) for q in r]
            if first.setdefault(key[0], own) != own:
                raise BadFileError(f"{experiment}: {key[0]} runs were evaluated on different held-out mazes")
        bounds = first[key[0]]
        solved = [statistics.mean(r[i]["solved"] for r in runs) for i in range(len(bounds))]
        out.setdefault(key[0], {})[key] = [(lo, hi, s, n) for (lo, hi, n), s in zip(bounds, solved)]
    return out


def wall_seconds(curves: list[dict]) -> list[float]:
    """Training seconds at each curve row, summed from each rollout's steps and its steps per second."""
    out, t, steps = [], 0.0, 0
    for r in curves:
        t += (r["timesteps"] - steps) / max(float(r["steps_per_second"] or 1e-9), 1e-9)
        steps = r["timesteps"]
        out.append(t)
    return out


def comparison_png(experiment: Path, path: Path) -> Figure:
    """Each variant's max checkpoint, mazes solved (and held-out share, where logged) against timesteps:
    the mean over its seeds, their range shaded; then each run's max checkpoint against its training
    seconds (what a run learns per second of this machine)."""
    runs = [(_read(p), p.parent) for p in sorted(Path(experiment).rglob("run.json"))]
    keys = sorted({(run["dataset"], run["reward"], run["variant"]) for run, _ in runs})
    seeds = {k: sum((r["dataset"], r["reward"], r["variant"]) == k for r, _ in runs) for k in keys}
    varying = [i for i in range(3) if len({k[i] for k in keys}) > 1] or [2]  # the title says the rest
    name_of = {k: " ".join(str(k[i]) for i in varying) + f" ({seeds[k]} seed{'s' * (seeds[k] > 1)})" for k in keys}
    colour = dict(zip(keys, palette(len(keys))))

    def lines(column):
        """A line per variant that logged `column` (the max checkpoint only of paid runs from maze 0)."""
        keep = checkpoints_from_maze_0 if column == "max_checkpoint" else None
        curves = curve_over_seeds(experiment, column, keep=keep)
        return [
            Series([(t, m) for t, m, _, _ in points], colour[k], [(t, lo, hi) for t, _, lo, hi in points], name_of[k])
            for k, points in sorted(curves.items())
        ]

    name = Path(experiment).name
    panels = []
    for label, column in (
        ("max checkpoint crossed", "max_checkpoint"), ("mazes solved per episode", "mazes_solved"),
        ("checkpoints paid per episode", "checkpoints_paid"), ("held-out mazes solved", "heldout_solved"),
    ):  # fmt: skip
        if drawn := lines(column):  # the last two only runs of later versions have
            panels.append((label, drawn))
    figure = line_panels(path, f"{name}: each variant, mean and range over its seeds", panels, "timesteps")
    per_second, labelled = [], set()
    for run, folder in runs:
        agent = agent_folder(folder)
        curves = read_tsv(agent / "curves.tsv") or []
        if checkpoints_from_maze_0(_read(agent / "metrics.json")):
            k = (run["dataset"], run["reward"], run["variant"])
            points = [(t, r["max_checkpoint"]) for r, t in zip(curves, wall_seconds(curves))]
            per_second.append(Series(points, colour[k], label="" if k in labelled else name_of[k]))
            labelled.add(k)  # a variant's seeds share its colour and one legend entry
    if per_second:
        title = f"{name}: each run against its training seconds"
        line_panels(path.with_name(path.stem + "_seconds.png"), title, [("max checkpoint crossed", per_second)],
                    "training seconds")  # fmt: skip
    return figure


def redraw_agent_curves(experiment: Path) -> list[Path]:
    """Every agent run's curves.png under `experiment` (<experiment>/<dataset>/...) drawn again from its
    curves.tsv (beside its metrics.json), titled as the agent stage titles it; returns the figures written."""
    written = []
    for tsv in sorted(Path(experiment).rglob("curves.tsv")):
        rows, metrics = (
            read_tsv(tsv),
            _read(tsv.parent / "metrics.json") if (tsv.parent / "metrics.json").exists() else {},
        )
        if not rows or "max_checkpoint" not in rows[0] or "reward" not in metrics:
            continue  # not an agent's curves (an encoder's: per epoch)
        name = tsv.relative_to(experiment).parts[0]  # <experiment>/<dataset>/...: the dataset's name
        title = f"{name}, {metrics['reward']} reward, checkpoints every {metrics['checkpoint_every']}"
        curves_png(tsv.with_suffix(".png"), rows, title)
        written.append(tsv.with_suffix(".png"))
    return written


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", type=Path, help="a folder of run folders, e.g. reports/experiments/agent_probes")
    parser.add_argument(
        "--curves", action="store_true", help="also redraw each agent run's curves.png from its curves.tsv"
    )
    args = parser.parse_args(argv)
    if args.curves:
        print(f"{args.experiment}: {len(redraw_agent_curves(args.experiment))} agent curves.png redrawn")
    if not any(args.experiment.rglob("run.json")):
        return  # an experiment of before run.json: no runs table
    path = write_runs(args.experiment)
    comparison_png(args.experiment, args.experiment / "comparison.png")
    print(f"{path}: {len(read_runs(path))} runs; {args.experiment / 'comparison.png'} draws them")


if __name__ == "__main__":
    run_cli(main)
