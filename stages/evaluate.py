"""Stage `evaluate`: the trained agents rolled out, "up to what checkpoint the agent reaches" (§5.3).

Three conditions, each played once with deterministic actions (the policy's most likely) and once
per seed of `evaluate.seeds` with actions sampled from it:
    train             the training sequence from maze 0 (its first `evaluate.train_mazes` mazes), the
                      task as the agent was trained on it
    heldout           each of the first `evaluate.heldout_mazes` mazes of the test split (never seen by
                      the encoders; nor by the agent, unless its training episodes got that far: the
                      paper's task trains on the whole video, `task.start: random` on the train split
                      alone; runs.tsv's `heldout_in_training` says) as a one-maze sequence of its own,
                      paid at the checkpoints of its own expert demo: does the agent follow checkpoints
                      it never saw?
    heldout_sequence  those mazes as one sequence, scored on mazes solved only: each maze gets
                      `task.time_limit` steps, which checkpoints do not extend (the policy's goal input
                      still moves along them)

    python -m stages.evaluate maze16_10k tdc      # what `dvc repro` runs

Writes `reports/eval/<dataset>/<reward>/{metrics.json, agent.gif}` and
`data/eval/<dataset>/<reward>/rollouts.mcap` (every episode, topics /agent/frame and
/agent/image: stages/records.py; each intermediate maze's goal frame too, `observed: false`, which
the env replaces by the next maze's start in what the policy sees). metrics.json also says where the
deterministic agent's steps beyond the expert's go on the training mazes it solved (`train_extra_steps`:
its actions and the expert's by kind, mazes by extra steps). `--model` and `--out` evaluate
a model from elsewhere (e.g. an experiment's) into a folder of its own.
"""

from __future__ import annotations

import io
import time
from collections import Counter
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from tqdm import tqdm

from stages import paper
from stages.agent.model_file import AgentModelError, load_model, trained_task  # noqa: F401  (re-exported)
from stages.agent.rollout import (
    CONDITIONS,
    Condition,
    Episode,
    Policy,
    heldout_ids,
    play,
    ppo_policy,
    run_figures,
    sequences_condition,
)
from stages.atomic import atomic_path, write_json
from stages.errors import run_cli
from stages.params import DatasetParams, EvaluateParams, PairsParams, TaskParams, load_params
from stages.paths import DatasetPaths
from stages.records import ROLLOUT, Frames, read_frames, read_mazes, write_mcap
from stages.task.rewards import reward_encoder, reward_parser
from stages.world.batched import ACTION_NAMES
from stages.world.maze import read_pose
from stages.world.render import png, render_frames

#: Figures of one run (one sampler over one condition's episodes).
FIGURES = ("mazes_solved", "solved_fraction", "max_checkpoint", "checkpoint_fraction", "mean_steps_per_maze",
           "steps_ratio_to_expert")  # fmt: skip


def build_conditions(
    dataset: DatasetParams, reward: str, checkpoint_every: int, task: TaskParams, pairs: PairsParams,
    params: EvaluateParams, demos_dir: Path, encoder_path: Path | None,
) -> tuple[list[Condition], bool]:  # fmt: skip
    """The three conditions' envs (the task as `make_env` builds it for training), and whether the
    held-out mazes were seen by the encoders."""
    frames, mazes = read_frames(Path(demos_dir) / "frames.parquet"), read_mazes(Path(demos_dir) / "mazes.parquet")
    seeds = [-1] + [params.seed + s for s in range(params.seeds)]
    heldout, seen = heldout_ids(mazes, len(frames), pairs, params.heldout_mazes, checkpoint_every)
    train_ids = np.arange(min(params.train_mazes, len(mazes)))
    encoder = reward_encoder(dataset, reward, encoder_path)
    condition = partial(sequences_condition, frames=frames, mazes=mazes, dataset=dataset, task=task, encoder=encoder,
                        checkpoint_every=checkpoint_every, seeds=seeds, where=str(demos_dir))  # fmt: skip
    return [
        condition("train", id_lists=[train_ids]),
        condition("heldout", id_lists=[[m] for m in heldout]),
        condition("heldout_sequence", id_lists=[heldout], maze_step_limit=task.time_limit),
    ], seen


def condition_metrics(episodes: list[Episode], sparse: bool) -> dict:
    """The deterministic run's figures and the sampled runs' mean, std, min and max over seeds."""
    runs: dict[int, list[Episode]] = {}
    for e in episodes:
        runs.setdefault(e.seed, []).append(e)
    figures = {seed: run_figures(eps) for seed, eps in runs.items()}
    if sparse:  # no checkpoint is ever paid: the figures do not apply
        for f in figures.values():
            f["max_checkpoint"] = f["checkpoint_fraction"] = None
    out = {"mazes": sum(len(e.expert_length) for e in runs[-1]), "deterministic": figures.pop(-1)}
    if figures:
        spread = {}
        for k in FIGURES:
            v = np.array([f[k] for f in figures.values() if f[k] is not None], dtype=float)
            spread[k] = (
                {"mean": round(float(v.mean()), 4), "std": round(float(v.std()), 4),
                 "min": round(float(v.min()), 4), "max": round(float(v.max()), 4)} if len(v) else None
            )  # fmt: skip
        out["sampled"] = {"seeds": len(figures), **spread}
    return out


def heldout_by_length(episodes: list[Episode], conditions: list[Condition]) -> dict:
    """The deterministic held-out run maze by maze, sorted by the expert's actions (where does the agent
    fail?), and summed up by quartile of that length."""
    cond = next(c for c in conditions if c.name == "heldout")
    mazes = [
        {"maze": int(cond.mazes[e.env].source_maze.iloc[0]), "expert_actions": int(e.expert_length[0]),
         "solved": e.solved > 0, "steps": e.maze_steps[0] if e.solved else None}
        for e in episodes if e.seed < 0
    ]  # fmt: skip
    mazes.sort(key=lambda m: (m["expert_actions"], m["maze"]))
    quartiles = []
    for part in np.array_split(np.arange(len(mazes)), min(4, len(mazes))) if mazes else []:
        group = [mazes[i] for i in part]
        quartiles.append({"expert_actions": [group[0]["expert_actions"], group[-1]["expert_actions"]],
                          "mazes": len(group), "solved": sum(m["solved"] for m in group)})  # fmt: skip
    return {"by_quartile": quartiles, "mazes": mazes}


def extra_steps(episodes: list[Episode], condition: Condition) -> dict:
    """Where the deterministic agent's steps beyond the expert's go, over the mazes it solved: its actions
    and the expert's by kind, and the mazes by their extra steps, 0, 1, 2, … (why its steps per maze exceed
    the expert's: three turns for one, or a detour)."""
    agent, expert, extra = Counter(), Counter(), Counter()
    for e in episodes:
        if e.seed >= 0:
            continue
        video, f = condition.videos[e.env], e.frames
        for k in range(e.solved):
            in_maze = f["seq_maze"] == k
            own, maze = f["action"][in_maze & (f["action"] >= 0)], f["maze"][in_maze][0]
            demo = video.action[(video.maze_id == maze) & (video.action >= 0)]
            agent.update(ACTION_NAMES[a] for a in own)
            expert.update(ACTION_NAMES[a] for a in demo)
            extra[len(own) - len(demo)] += 1
    by_kind = lambda counts: {a: counts[a] for a in ACTION_NAMES if counts[a]}  # noqa: E731
    return {"mazes": sum(extra.values()), "agent_actions": by_kind(agent), "expert_actions": by_kind(expert),
            "mazes_by_extra_steps": [extra[k] for k in range(max(extra, default=-1) + 1)]}  # fmt: skip


def heading_cells(cond: Condition, e: int, checkpoint: np.ndarray, maze_rows: np.ndarray) -> np.ndarray:
    """int64[n, 2]: the cell (x, y) of the checkpoint each frame heads to, (−1, −1) where it lies in
    another maze (or there is none)."""
    seq = cond.envs[e].seq
    if seq.num_checkpoints == 0:
        return np.full((len(checkpoint), 2), -1)
    m = seq.checkpoint_maze
    x, y, _, _ = read_pose(seq.checkpoint_obs, seq.door_pos[m], seq.num_doors[m])
    out = np.stack([x, y], axis=1)[np.maximum(checkpoint, 0)]
    out[(checkpoint < 0) | (seq.checkpoint_maze[np.maximum(checkpoint, 0)] != maze_rows)] = -1
    return out


def pictures(obs: np.ndarray, cells: np.ndarray, tile_px: int) -> np.ndarray:
    """RGB renders of the frames, the cell each heads to outlined in white (no minigrid object is white)."""
    img = render_frames(obs, tile_px)
    for f in np.flatnonzero(cells[:, 0] >= 0):
        x, y = cells[f] * tile_px
        box = img[f, y : y + tile_px, x : x + tile_px]
        box[[0, -1], :], box[:, [0, -1]] = 255, 255
    return img


def render_deterministic(conditions: list[Condition], episodes: dict[str, list[Episode]], tile_px: int) -> dict:
    """(condition, env) → RGB pictures of its deterministic episode's frames (`pictures`), rendered once
    for both the MCAP images and the GIF."""
    return {
        (cond.name, ep.env): pictures(ep.frames["obs"], heading_cells(cond, ep.env, ep.frames["checkpoint"],
                                                                      ep.frames["seq_maze"]), tile_px)
        for cond in conditions for ep in episodes[cond.name] if ep.seed < 0
    }  # fmt: skip


def write_rollouts(path: Path, conditions: list[Condition], episodes: dict[str, list[Episode]], rendered: dict) -> int:
    """Every episode into one MCAP file, one after another; PNG images of the deterministic ones
    (`rendered`). Returns the frame count."""
    parts, images, offset, number = [], {}, 0, 0
    for cond in conditions:
        for ep in episodes[cond.name]:
            f = ep.frames
            n = len(f["obs"])
            parts.append({**f, "condition": np.full(n, cond.name, object), "seed": np.full(n, ep.seed),
                          "episode": np.full(n, number)})  # fmt: skip
            if ep.seed < 0:
                rgb = rendered[cond.name, ep.env]
                images.update({offset + k: png(rgb[k]) for k in range(n)})
            offset, number = offset + n, number + 1
    cat = lambda k: np.concatenate([p[k] for p in parts])  # noqa: E731
    frames = Frames(index=np.arange(offset), maze_id=cat("maze"), t=cat("t"), obs=cat("obs"),
                    action=cat("action").astype(np.int8))  # fmt: skip
    extra = {k: cat(k) for k in ("condition", "seed", "episode", "checkpoint", "reward", "observed")}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_mcap(path, frames, images, recording=ROLLOUT, extra=extra)
    return offset


def write_gif(path: Path, conditions: list[Condition], episodes: dict[str, list[Episode]], rendered: dict, mazes: int):
    """The deterministic agent's first `mazes` training mazes, then its first `mazes` held-out mazes, at
    the video clock (100 ms a frame), the checkpoint it heads to outlined (`rendered`)."""
    from PIL import Image

    clips = []
    for cond in conditions[:2]:
        for ep in episodes[cond.name]:
            if ep.seed >= 0:
                continue
            seq_maze = ep.frames["seq_maze"]
            keep = (seq_maze if cond.name == "train" else np.full(len(seq_maze), ep.env)) < mazes
            if keep.any():
                clips.append(rendered[cond.name, ep.env][keep])
    if not clips:
        return
    frames = [Image.fromarray(f) for f in np.concatenate(clips)]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=100, loop=0)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def load_agent(model_path: Path, dataset: DatasetParams, reward: str, checkpoint_every: int) -> PPO:
    """The trained model, read without unpickling (`model_file`); a clear error if it is not one of this
    dataset's grid and this reward."""
    want = {"grid_size": dataset.grid_size, "reward": reward, "checkpoint_every": checkpoint_every}
    return load_model(Path(model_path), device="cpu", expect=want)


def evaluate_agent(conditions: list[Condition], policy_for: Callable[[Condition], Policy], progress=False):
    """Each condition's episodes under its policy."""
    return {c.name: play(c, policy_for(c)) for c in tqdm(conditions, desc="evaluate", disable=not progress)}


def run_evaluate(
    dataset_name: str, dataset: DatasetParams, reward: str, checkpoint_every: int, task: TaskParams,
    pairs: PairsParams, params: EvaluateParams, demos_dir: Path, encoder_path: Path | None, model_path: Path,
    rollouts_path: Path, report_dir: Path, progress: bool = False,
) -> dict:  # fmt: skip
    """The whole stage for one agent; returns the metrics written to `report_dir/metrics.json`."""
    t0 = time.perf_counter()
    torch.set_num_threads(1)  # batches of a few hundred observations: one thread is as fast
    model = load_agent(model_path, dataset, reward, checkpoint_every)
    task = trained_task(task, model.maze_run)  # what the policy sees and does, and its rule, as it was trained
    conditions, seen = build_conditions(dataset, reward, checkpoint_every, task, pairs, params, demos_dir, encoder_path)
    episodes = evaluate_agent(conditions, lambda c: ppo_policy(model, c), progress)
    play_seconds = time.perf_counter() - t0
    rendered = render_deterministic(conditions, episodes, params.image_tile_px)
    frames = write_rollouts(Path(rollouts_path), conditions, episodes, rendered)
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    write_gif(report_dir / "agent.gif", conditions, episodes, rendered, params.gif_mazes)
    metrics = {
        "dataset": dataset_name,
        "reward": reward,
        "checkpoint_every": checkpoint_every,
        "model_timesteps": int(model.num_timesteps),
        **{name: condition_metrics(eps, reward == "sparse") for name, eps in episodes.items()},
        "heldout_by_length": heldout_by_length(episodes["heldout"], conditions),
        "train_extra_steps": extra_steps(episodes["train"], next(c for c in conditions if c.name == "train")),
        "heldout_seen_by_encoders": seen,
        "paper": paper.AGENTS.get((dataset.grid_size, checkpoint_every, reward)),
        "frames": frames,
        "timing": {"play_seconds": round(play_seconds, 1), "total_seconds": round(time.perf_counter() - t0, 1)},
    }
    write_json(report_dir / "metrics.json", metrics)
    return metrics


def main(argv: list[str] | None = None) -> None:
    parser = reward_parser(__doc__)
    parser.add_argument("--model", type=Path, help="another model.zip (default: the agent stage's)")
    parser.add_argument("--encoder", type=Path, help="the encoder that model was trained with (default: the stage's)")
    parser.add_argument("--out", type=Path, help="write metrics.json, agent.gif and rollouts.mcap here instead")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    paths = DatasetPaths(args.dataset)
    metrics = run_evaluate(
        args.dataset, params.dataset(args.dataset), args.reward, params.checkpoint_every, params.task,
        params.pairs, params.evaluate, paths.demos,
        args.encoder or (paths.encoder(args.reward) if args.reward != "sparse" else None),
        args.model or paths.agent_model(args.reward), args.out / "rollouts.mcap" if args.out else
        paths.rollouts(args.reward), args.out or paths.eval_reports(args.reward), progress=True,
    )  # fmt: skip
    for name in CONDITIONS:
        d = metrics[name]["deterministic"]
        print(f"{args.dataset} {args.reward} {name}: {d['mazes_solved']} of {metrics[name]['mazes']} mazes solved, "
              f"max checkpoint {d['max_checkpoint']}, steps/expert {d['steps_ratio_to_expert']}")  # fmt: skip


if __name__ == "__main__":
    run_cli(main)
