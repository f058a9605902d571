"""Stage `evaluate`: the trained agents rolled out, "up to what checkpoint the agent reaches" (§5.3).

Three conditions, each played once with deterministic actions (the policy's most likely) and once
per seed of `evaluate.seeds` with actions sampled from it:
    train             the training sequence from maze 0 (its first `evaluate.train_mazes` mazes), the
                      task as the agent was trained on it
    heldout           each of the first `evaluate.heldout_mazes` mazes of the test split (never seen by
                      the encoders nor by the agent) as a one-maze sequence of its own, paid at the
                      checkpoints of its own expert demo: does the agent follow checkpoints it never saw?
    heldout_sequence  those mazes as one sequence, scored on mazes solved only: each maze gets
                      `task.time_limit` steps, which checkpoints do not extend (the policy's goal input
                      still moves along them)

    python -m stages.evaluate maze16_10k tdc      # what `dvc repro` runs

Writes `reports/eval/<dataset>/<reward>/{metrics.json, agent.gif}` and
`data/eval/<dataset>/<reward>/rollouts.mcap` (every episode, topics /agent/frame and
/agent/image: stages/records.py). `--model` and `--out` evaluate a model from elsewhere
(e.g. an experiment's) into a folder of its own.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from tqdm import tqdm

from stages import paper
from stages.agent.model_file import AgentModelError, load_model  # noqa: F401  (re-exported)
from stages.atomic import atomic_path, write_json
from stages.errors import run_cli
from stages.params import DatasetParams, EvaluateParams, PairsParams, TaskParams, load_params
from stages.paths import DatasetPaths
from stages.records import ROLLOUT, Frames, read_frames, read_mazes, select_mazes, split_ranges, write_mcap
from stages.task import MazeSequence, MazeSequenceEnv
from stages.task.rewards import REWARDS, reward_encoder, task_env
from stages.world.maze import read_pose
from stages.world.render import png, render_frames

CONDITIONS = ("train", "heldout", "heldout_sequence")
#: Figures of one run (one sampler over one condition's episodes).
FIGURES = ("mazes_solved", "solved_fraction", "max_checkpoint", "checkpoint_fraction", "mean_steps_per_maze",
           "steps_ratio_to_expert")  # fmt: skip

#: actions of a batch of observations: (obs dict, maze index in its sequence, step in the maze) → int64[n].
Policy = Callable[[dict, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Condition:
    """Envs played in lockstep, each a sequence (its video and maze rows beside it) with one sub-env
    per sampler: seeds[j] = −1 for deterministic actions, else the seed of sub-env j's sampling."""

    name: str
    envs: list[MazeSequenceEnv]
    videos: list[Frames]
    mazes: list  # each env's mazes.parquet rows (column source_maze: the dataset's maze id)
    seeds: list[int]
    maze_step_limit: int | None = None  # heldout_sequence: steps a maze may take


@dataclass
class Episode:
    """One sub-env's first episode: its figures and its frames (the observations, then the last one)."""

    condition: str
    seed: int
    env: int
    maze_steps: list[int]  # steps of each maze solved
    max_checkpoint: int  # last checkpoint paid, −1 none
    checkpoints: int  # checkpoints of its sequence
    expert_length: np.ndarray  # of the sequence's mazes
    #: per frame: obs, maze (the dataset's id), seq_maze (its index in the sequence), t, action (−1 on the
    #: last frame), checkpoint (the one it heads to, −1 none), reward
    frames: dict = field(repr=False)

    @property
    def solved(self) -> int:
        return len(self.maze_steps)


def heldout_ids(mazes, num_frames: int, pairs: PairsParams, count: int, every: int) -> tuple[np.ndarray, bool]:
    """The first `count` mazes of the test split whose demo holds a checkpoint (at least `every` steps;
    a shorter one, a sequence of its own, pays nothing), and whether the encoders saw them (`pairs.split:
    video` trains on every maze: then the video's last mazes stand in)."""
    test = split_ranges(mazes.first_frame.to_numpy(), num_frames, pairs)["test"]
    pool = np.arange(test.maze_lo, test.maze_hi)
    if pairs.split == "video":
        pool = pool[::-1]
    pool = pool[mazes.expert_length.to_numpy()[pool] + mazes.prefix_length.to_numpy()[pool] >= every]
    return np.sort(pool[:count]), pairs.split == "video"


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

    def condition(name, id_lists, limit=None):
        envs, videos, rows = [], [], []
        for ids in id_lists:
            video, maze_rows = select_mazes(frames, mazes, ids)
            seq = MazeSequence.from_frames(video, maze_rows, dataset.grid_size, checkpoint_every, str(demos_dir))
            envs.append(task_env(seq, encoder, task, len(seeds)))
            videos.append(video)
            rows.append(maze_rows)
        return Condition(name, envs, videos, rows, seeds, limit)

    return [
        condition("train", [train_ids]),
        condition("heldout", [[m] for m in heldout]),
        condition("heldout_sequence", [heldout], task.time_limit),
    ], seen


def heading(env: MazeSequenceEnv) -> np.ndarray:
    """The checkpoint each sub-env heads to (its pointer), −1 where there is none (sparse, or all passed)."""
    if not env._embedding:
        return np.full(env.num_envs, -1)
    return np.where(env.pointer < env.seq.num_checkpoints, env.pointer, -1)


def play(cond: Condition, policy: Policy) -> list[Episode]:
    """Run every sub-env of `cond` to the end of its first episode, recording each frame."""
    envs, n = cond.envs, len(cond.seeds)
    obs = [e.reset()[0] for e in envs]
    t = [np.zeros(n, np.int64) for _ in envs]
    active = [np.ones(n, bool) for _ in envs]
    log: list[list[dict]] = [[] for _ in envs]  # per env, per step: arrays over its sub-envs
    steps: list[list[list[int]]] = [[[] for _ in range(n)] for _ in envs]
    ends: list[dict[int, tuple[int, dict]]] = [{} for _ in envs]  # sub-env → (steps, its last frame)
    while any(a.any() for a in active):
        batch = {k: np.concatenate([o[k] for o in obs]) for k in obs[0]}
        actions = policy(batch, np.concatenate([e.maze for e in envs]), np.concatenate(t)).reshape(len(envs), n)
        for e, env in enumerate(envs):
            if not active[e].any():
                continue
            maze, solved, toward = env.maze.copy(), env.solved.copy(), heading(env)
            new_obs, reward, terminated, truncated, info = env.step(actions[e])
            log[e].append({"obs": obs[e]["grid"], "maze": maze, "t": t[e], "action": actions[e], "reward": reward,
                           "checkpoint": toward})  # fmt: skip
            for i in np.flatnonzero(active[e] & (env.solved > solved)):
                steps[e][i].append(int(t[e][i]) + 1)
            t[e] = info["maze_steps"].astype(np.int64)
            ended = terminated | truncated
            if cond.maze_step_limit is not None:
                ended |= t[e] >= cond.maze_step_limit
            toward = heading(env)
            for i in np.flatnonzero(active[e] & ended):
                last = {"obs": new_obs["grid"][i], "maze": env.maze[i], "t": t[e][i], "paid": env.last_paid[i],
                        "checkpoint": toward[i]}  # fmt: skip
                ends[e][i] = (len(log[e]), last)
            active[e] &= ~ended
            obs[e] = new_obs
    episodes = []
    for e, env in enumerate(envs):
        source = cond.mazes[e].source_maze.to_numpy()
        for i, seed in enumerate(cond.seeds):
            end, last = ends[e][i]
            rows = log[e][:end]
            frames = {
                "obs": np.stack([r["obs"][i] for r in rows] + [last["obs"]]),
                "seq_maze": np.array([r["maze"][i] for r in rows] + [last["maze"]]),
                "t": np.array([r["t"][i] for r in rows] + [last["t"]]),
                "action": np.array([r["action"][i] for r in rows] + [-1]),
                "checkpoint": np.array([r["checkpoint"][i] for r in rows] + [last["checkpoint"]]),
                "reward": np.array([r["reward"][i] for r in rows] + [0.0], np.float32),
            }
            frames["maze"] = source[frames["seq_maze"]]
            episodes.append(Episode(cond.name, seed, e, steps[e][i], int(last["paid"]), env.seq.num_checkpoints,
                                    cond.mazes[e].expert_length.to_numpy(), frames))  # fmt: skip
    return episodes


def ppo_policy(model: PPO, cond: Condition) -> Policy:
    """The model's actions: the most likely where seeds[j] < 0, else sampled with a generator per sub-env
    (seed, condition, env), so a sub-env's actions do not depend on how many others play beside it."""
    k = CONDITIONS.index(cond.name)
    gens = [np.random.default_rng([s, k, e]) if s >= 0 else None for e in range(len(cond.envs)) for s in cond.seeds]
    deterministic = np.array([g is None for g in gens])

    def act(obs, maze, t):
        with torch.no_grad():
            obs_t, _ = model.policy.obs_to_tensor(obs)
            probs = model.policy.get_distribution(obs_t).distribution.probs.float().cpu().numpy()
        u = np.array([g.random() if g is not None else 0.0 for g in gens])
        cdf = np.cumsum(probs, axis=1)
        sampled = np.minimum((cdf < (u * cdf[:, -1])[:, None]).sum(1), probs.shape[1] - 1)
        return np.where(deterministic, probs.argmax(1), sampled)

    return act


def run_figures(episodes: list[Episode]) -> dict:
    """One run's figures over its episodes (None where undefined: no maze solved, no checkpoint)."""
    mazes = sum(len(e.expert_length) for e in episodes)
    solved = sum(e.solved for e in episodes)
    steps = [s for e in episodes for s in e.maze_steps]
    expert = sum(int(e.expert_length[: e.solved].sum()) for e in episodes)
    paid = [(e.max_checkpoint + 1) / e.checkpoints for e in episodes if e.checkpoints]
    return {
        "mazes_solved": solved,
        "solved_fraction": round(solved / mazes, 4),
        "max_checkpoint": max(e.max_checkpoint for e in episodes),
        "checkpoint_fraction": round(float(np.mean(paid)), 4) if paid else None,
        "mean_steps_per_maze": round(float(np.mean(steps)), 3) if steps else None,
        "steps_ratio_to_expert": round(sum(steps) / expert, 4) if steps else None,
    }  # fmt: skip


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
    extra = {k: cat(k) for k in ("condition", "seed", "episode", "checkpoint", "reward")}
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
        "heldout_seen_by_encoders": seen,
        "paper": paper.AGENTS.get((dataset.grid_size, checkpoint_every, reward)),
        "frames": frames,
        "timing": {"play_seconds": round(play_seconds, 1), "total_seconds": round(time.perf_counter() - t0, 1)},
    }
    write_json(report_dir / "metrics.json", metrics)
    return metrics


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", help="a key of `datasets` in params.yaml")
    parser.add_argument("reward", choices=REWARDS)
    parser.add_argument("--params", default="params.yaml")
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
