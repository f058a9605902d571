"""Stage `agent`: PPO on the maze sequence, rewarded at embedding checkpoints (the paper's §4.2, §5.2).

One run per dataset × reward:
    sparse   +1 per maze goal: the pure-RL baseline; the policy sees the grid only
    vae      +1 at each checkpoint of the expert video reached in the VAE's embedding
    tdc      the same in the TDC's embedding (the paper's method)
`vae` and `tdc` policies also see the next checkpoint's embedding (the goal).

    python -m stages.agent maze16_10k tdc        # what `dvc repro` runs

Writes `data/agents/<dataset>/<reward>/model.zip` (stable-baselines3's format without pickle,
stages/agent/model_file.py; `maze_run` holds the dataset, reward, checkpoint_every and policy) and
`reports/agents/<dataset>/<reward>/{metrics.json, curves.tsv, curves.png}`. Every
`agent.save_every` rollouts a resume folder `.resume/` goes beside the model
(stages/agent/resume.py): a run interrupted anywhere resumes from the last one and ends with the
model bytes of an uninterrupted run. Same params → same curves on the same machine and thread count,
but for the timing columns.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from tqdm import tqdm

from stages import paper
from stages.agent.figure import curves_png
from stages.agent.model_file import policy_kwargs, run_record, save_model, schedules
from stages.agent.policy import FlooredPolicy
from stages.agent.resume import discard_resume, load_resume, save_resume
from stages.agent.rollout import heldout_ids, play, ppo_policy, run_figures, sequences_condition
from stages.agent.vec_env import SB3VecEnv
from stages.atomic import atomic_path, pid_lock, write_json
from stages.errors import InputError
from stages.params import AgentParams, DatasetParams, PairsParams, ParamsError, TaskParams, load_params
from stages.paths import DatasetPaths
from stages.records import read_frames, read_mazes, split_ranges
from stages.runtime import cpu_has_bf16, fingerprint, resolve_device
from stages.task import MazeSequence, rule
from stages.task.rewards import reward_encoder, reward_parser, task_env

#: One row per rollout. The episode columns summarise the last `WINDOW` episodes to end (empty before
#: the first): steps per solved maze (Figures 8-10), the highest checkpoint crossed (Figure 11: from
#: maze 0, so empty under random starts), the checkpoints an episode was paid on average;
#: heldout_solved and heldout_solved_sampled, every `agent.heldout_every` rollouts and at the last, the
#: share of held-out mazes the policy solves with its most likely and with sampled actions (`HeldoutCheck`).
#: The update columns are the figures of the PPO update after the rollout (`UPDATE_FIGURES`) and the
#: entropy bonus it used (ent_coef).
CURVE_COLUMNS = (
    "timesteps", "episodes", "mean_steps_per_maze", "max_checkpoint", "mazes_solved", "episode_return",
    "checkpoints_paid", "heldout_solved", "heldout_solved_sampled",
    "entropy", "ent_coef", "value_loss", "approx_kl", "clip_fraction", "explained_variance", "steps_per_second",
)  # fmt: skip
#: Curve column → SB3's logger key (its means over the update's minibatches); entropy is the policy's
#: mean entropy in nats, which SB3 logs negated as the entropy bonus's loss.
UPDATE_FIGURES = {
    "entropy": "train/entropy_loss", "value_loss": "train/value_loss", "approx_kl": "train/approx_kl",
    "clip_fraction": "train/clip_fraction", "explained_variance": "train/explained_variance",
}  # fmt: skip
WINDOW = 16
#: `agent.entropy_target`'s controller: the bonus's factor per update and its ceiling.
ENTROPY_STEP, ENT_COEF_CAP = 1.05, 1.0


def training_mazes(task: TaskParams, pairs: PairsParams, mazes) -> int | None:
    """How many of the video's first mazes the agent trains on: all (None) as the paper, from maze 0
    (or, `frontier`, from mazes it has reached); with `task.start: random`, the train split's alone, so
    that no held-out (test split) maze is ever a start nor reached."""
    if task.start != "random":
        return None
    if pairs.split != "maze":
        raise ParamsError("task.start = 'random' needs pairs.split = 'maze': a test split of mazes to hold out")
    frames = int((mazes.prefix_length + mazes.expert_length + 1).sum())  # the maze bounds are what counts
    split = split_ranges(mazes.first_frame.to_numpy(), frames, pairs)
    assert split["train"].maze_lo == 0 and split["train"].maze_hi <= split["test"].maze_lo
    return split["train"].maze_hi


def make_env(
    dataset: DatasetParams, reward: str, checkpoint_every: int, task: TaskParams, n_envs: int,
    demos_dir: Path, encoder_path: Path | None, truncation: str = "bootstrap",
    pairs: PairsParams | None = None, gamma: float = 0.99,
) -> SB3VecEnv:  # fmt: skip
    """The training task of one reward, as SB3 takes it; `truncation` as `agent.truncation`, `gamma`
    the agent's (for shaping), `pairs` the split that `task.start: random` trains within."""
    encoder = reward_encoder(dataset, reward, encoder_path)
    keep = training_mazes(task, pairs or PairsParams(), read_mazes(Path(demos_dir) / "mazes.parquet"))
    sequence = MazeSequence.from_demos(demos_dir, dataset.grid_size, checkpoint_every, keep, task.goal_checkpoints)
    env = task_env(sequence, encoder, task, n_envs, gamma)
    return SB3VecEnv(env, bootstrap_truncation=truncation == "bootstrap")


class HeldoutCheck:
    """The policy played on the first `count` test-split mazes, each a sequence of its own paid at its
    own checkpoints (evaluate's `heldout` condition), once with its most likely actions and once
    sampling them (the sampler's stream: `seed`): the shares it solves."""

    def __init__(self, dataset, reward, checkpoint_every, task, pairs, demos_dir, encoder_path, count: int, seed=0):
        frames, mazes = read_frames(Path(demos_dir) / "frames.parquet"), read_mazes(Path(demos_dir) / "mazes.parquet")
        try:
            ids, _ = heldout_ids(mazes, len(frames), pairs, count, checkpoint_every)
        except ParamsError as e:  # a dataset too small for a test split: no curve, the run goes on
            print(f"no held-out curve: {e}")
            ids = []
        encoder = reward_encoder(dataset, reward, encoder_path)
        self.condition = sequences_condition(
            "heldout", frames, mazes, [[m] for m in ids], dataset, checkpoint_every, task, encoder, [-1, seed],
            where=str(demos_dir),
        )  # fmt: skip

    def __call__(self, model: PPO) -> tuple[float | None, float | None]:
        """(deterministic share, sampled share); None, None without held-out mazes."""
        if not self.condition.envs:
            return None, None
        episodes = play(self.condition, ppo_policy(model, self.condition))
        share = lambda sampled: run_figures([e for e in episodes if (e.seed >= 0) == sampled])["solved_fraction"]  # noqa: E731
        return share(False), share(True)


def update_threads(params: AgentParams) -> int:
    """Torch threads for PPO's updates: `params.threads`, 0 = one per core."""
    return params.threads or os.cpu_count() or 1


def policy_bf16(precision: str, device: str) -> bool:
    """Run the features extractor in bf16? `auto`: where the hardware has bf16 units (CPU or CUDA)."""
    if precision != "auto":
        return precision == "bf16"
    return torch.cuda.is_bf16_supported() if resolve_device(device).type == "cuda" else cpu_has_bf16()


def ppo_settings(params: AgentParams) -> dict:
    """SB3 PPO's keyword arguments for the paper's settings (params.agent), policy aside."""
    return dict(
        learning_rate=schedules(params)["learning_rate"],
        n_steps=params.n_steps,
        batch_size=params.batch_size,
        n_epochs=params.n_epochs,
        gamma=params.gamma,
        gae_lambda=params.gae_lambda,
        clip_range=params.clip_range,
        ent_coef=params.ent_coef,
        vf_coef=params.vf_coef,
        max_grad_norm=params.max_grad_norm,
        seed=params.seed,
        device=params.device,
        verbose=0,
    )


def make_ppo(env: SB3VecEnv, params: AgentParams) -> PPO:
    """SB3 PPO with the paper's settings and our features extractor."""
    bf16 = policy_bf16(params.policy.precision, params.device)
    return PPO(FlooredPolicy, env, policy_kwargs=policy_kwargs(params.policy, bf16), **ppo_settings(params))


def adapted_ent_coef(coef: float, entropy: float, target: float, floor: float) -> float:
    """The entropy bonus after an update of mean entropy `entropy`: ×1.05 below `target`, ÷1.05 at or above
    it, within [floor, 1]. A one-sided form of SAC's temperature tuning: the agent's frontier moves only
    while it still explores where the last checkpoint left it, and runs stall once entropy collapses."""
    step = ENTROPY_STEP if entropy < target else 1 / ENTROPY_STEP
    return max(floor, min(coef * step, ENT_COEF_CAP))


class PhaseTimer(BaseCallback):
    """Seconds PPO spends collecting rollouts and updating the policy (each update runs between the end
    of one rollout and the start of the next); torch runs rollouts on one thread (a forward pass of
    n_envs observations gains nothing from more) and updates on `update_threads`."""

    def __init__(self, update_threads: int = 1):
        super().__init__()
        self.update_threads = update_threads
        self.rollout_seconds = self.update_seconds = 0.0
        self._rollout_start = self._update_start = 0.0

    def _on_rollout_start(self) -> None:
        torch.set_num_threads(1)
        self._rollout_start = time.perf_counter()
        if self._update_start:
            self.update_seconds += self._rollout_start - self._update_start
            self._after_update()

    def _after_update(self) -> None:
        pass

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        torch.set_num_threads(self.update_threads)
        self._update_start = time.perf_counter()
        self.rollout_seconds += self._update_start - self._rollout_start

    def _on_training_end(self) -> None:
        if self._update_start:
            self.update_seconds += time.perf_counter() - self._update_start


class TrainingLog(PhaseTimer):
    """Episode-end figures → one curve row per rollout; the progress bar; resume files between rollouts."""

    def __init__(
        self, rows: list[dict], total: int, save_every: int, save, progress: bool, update_threads: int = 1,
        returns: np.ndarray | None = None, recent: list[tuple[int, int, float, float, int]] = (),
        heldout: Callable[[PPO], tuple] | None = None, heldout_every: int = 0, from_maze_0: bool = True,
        entropy_target: float | None = None, ent_coef_floor: float = 0.0,
    ):  # fmt: skip
        super().__init__(update_threads)
        self.entropy_target, self.ent_coef_floor = entropy_target, ent_coef_floor
        self.from_maze_0 = from_maze_0  # episodes begin at maze 0: their max checkpoint is Figure 11's
        self.rows, self.total, self.save_every, self.save = rows, total, save_every, save
        self.heldout, self.heldout_every, self.heldout_seconds = heldout, heldout_every, 0.0
        self.recent: deque[tuple[int, int, float, float, int]] = deque(recent, maxlen=WINDOW)
        self.episodes = int(rows[-1]["episodes"]) if rows else 0
        self.progress = progress
        self._returns = None if returns is None else np.array(returns, dtype=np.float64)  # a resumed run's
        self._mark, self._steps_at_mark = 0.0, 0
        self._bar: tqdm | None = None

    def _on_training_start(self) -> None:
        if self._returns is None:
            self._returns = np.zeros(self.training_env.num_envs)
        self._mark, self._steps_at_mark = time.perf_counter(), self.num_timesteps
        if self.progress:
            self._bar = tqdm(total=self.total, initial=self.num_timesteps, unit="step", unit_scale=True, smoothing=0.1)

    def _after_update(self) -> None:
        figures = self._record_update()
        if self.entropy_target is not None:  # before the resume files: they carry the next update's bonus
            self.model.ent_coef = adapted_ent_coef(
                self.model.ent_coef, figures["entropy"], self.entropy_target, self.ent_coef_floor
            )
        if len(self.rows) % self.save_every == 0:  # after the update: a resumed run repeats no rollout
            self.save()

    def _record_update(self) -> dict[str, float]:
        """The update's figures onto the row of the rollout it learned from (4 digits); returns them unrounded."""
        logged = self.model.logger.name_to_value
        figures = {c: -logged[k] if c == "entropy" else logged[k] for c, k in UPDATE_FIGURES.items() if k in logged}
        self.rows[-1].update({c: float(f"{v:.4g}") for c, v in figures.items()})
        self.rows[-1]["ent_coef"] = float(f"{self.model.ent_coef:.4g}")
        return figures

    def _on_step(self) -> bool:
        rewards, dones = self.locals["rewards"], self.locals["dones"]
        self._returns += rewards
        for i in np.flatnonzero(dones):
            info = self.locals["infos"][i]
            solved, mean = int(info["mazes_solved"]), float(info["mean_steps_per_maze"])
            paid = int(info.get("checkpoints_paid", 0))
            self.recent.append((solved, int(info["max_checkpoint"]), mean, float(self._returns[i]), paid))
            self._returns[i] = 0.0
            self.episodes += 1
        return True

    def _on_rollout_end(self) -> None:
        super()._on_rollout_end()
        now = self._update_start
        rate = (self.num_timesteps - self._steps_at_mark) / max(now - self._mark, 1e-9)
        self._mark, self._steps_at_mark = now, self.num_timesteps
        row = {"timesteps": self.num_timesteps, "episodes": self.episodes, "steps_per_second": round(rate, 1)}
        row.update(window_stats(list(self.recent)))
        if not self.from_maze_0:
            row["max_checkpoint"] = None  # an index into the video from wherever the episode began
        row["heldout_solved"] = row["heldout_solved_sampled"] = None
        due = (len(self.rows) + 1) % max(self.heldout_every, 1) == 0 or self.num_timesteps >= self.total
        if self.heldout is not None and self.heldout_every and due:
            t = time.perf_counter()
            row["heldout_solved"], row["heldout_solved_sampled"] = self.heldout(self.model)
            spent = time.perf_counter() - t  # kept out of the update's seconds and the next rate
            self.heldout_seconds += spent
            self._update_start += spent
            self._mark += spent
        self.rows.append(row)
        if self._bar is not None:
            self._bar.update(self.num_timesteps - self._bar.n)
            shown = {"checkpoint": row["max_checkpoint"]} if self.from_maze_0 else {"paid": row["checkpoints_paid"]}
            self._bar.set_postfix(**shown, steps_per_maze=row["mean_steps_per_maze"], refresh=False)

    def _on_training_end(self) -> None:
        super()._on_training_end()
        if self.rows and self._update_start:  # the last rollout's update ran before training ended
            self._record_update()
        if self._bar is not None:
            self._bar.close()


def window_stats(episodes: list[tuple[int, int, float, float, int]]) -> dict:
    """Figures of a window of ended episodes (solved, max checkpoint, mean steps per solved maze, return,
    checkpoints paid); None where there is nothing to average (no episode, or no maze solved)."""
    if not episodes:
        return dict.fromkeys(
            ("mean_steps_per_maze", "max_checkpoint", "mazes_solved", "episode_return", "checkpoints_paid")
        )
    solved = np.array([e[0] for e in episodes])
    steps = np.array([e[2] for e in episodes])
    # Steps per solved maze, weighted by the mazes each episode solved (an episode's own mean is over its mazes).
    mean_steps = float((steps[solved > 0] * solved[solved > 0]).sum() / solved.sum()) if solved.sum() else None
    return {
        "mean_steps_per_maze": round(mean_steps, 3) if mean_steps is not None else None,
        "max_checkpoint": max(e[1] for e in episodes),
        "mazes_solved": round(float(solved.mean()), 3),
        "episode_return": round(float(np.mean([e[3] for e in episodes])), 3),
        "checkpoints_paid": round(float(np.mean([e[4] for e in episodes])), 3),
    }


def write_curves(path: Path, rows: list[dict]) -> None:
    """Curves as TSV, a DVC plot (x = timesteps); an empty cell where a figure is undefined."""
    cell = lambda v: "" if v is None else str(v)  # noqa: E731
    lines = ["\t".join(CURVE_COLUMNS)] + ["\t".join(cell(r.get(c)) for c in CURVE_COLUMNS) for r in rows]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def _file_digest(path: Path | None) -> str | None:
    return hashlib.md5(Path(path).read_bytes()).hexdigest() if path is not None else None


def run_agent(
    dataset_name: str,
    dataset: DatasetParams,
    reward: str,
    checkpoint_every: int,
    task: TaskParams,
    params: AgentParams,
    demos_dir: Path,
    encoder_path: Path | None,
    model_path: Path,
    report_dir: Path,
    progress: bool = False,
    pairs: PairsParams | None = None,
) -> dict:
    """Train one agent; returns the metrics written to `report_dir/metrics.json`. `pairs`: the split
    that `task.start: random` trains within (the default's when None)."""
    pairs = pairs or PairsParams()
    t0 = time.perf_counter()
    model_path, report_dir = Path(model_path), Path(report_dir)
    threads = update_threads(params)
    torch.set_num_threads(threads)  # the checkpoints' embedding too
    env = make_env(
        dataset, reward, checkpoint_every, task, params.n_envs, demos_dir, encoder_path, params.truncation, pairs,
        params.gamma,
    )  # fmt: skip
    mazes = read_mazes(Path(demos_dir) / "mazes.parquet")
    # One process at a time writes a run's resume files and model (a dvc process killed leaves its stage running).
    with pid_lock(model_path.with_name(".agent.lock")):
        # What a resume file must match to be resumed from: every input that changes the run.
        key = fingerprint(
            {
                "dataset": dataset.model_dump(), "reward": reward, "checkpoint_every": checkpoint_every,
                "task": task.model_dump(), "agent": params.model_dump(exclude={"datasets", "save_every"}),
                "pairs_split": [pairs.split, pairs.fractions.model_dump()] if task.start == "random" else None,
                "encoder": _file_digest(encoder_path if reward != "sparse" else None),
                "demos": _file_digest(Path(demos_dir) / "frames.parquet"),
            }
        )  # fmt: skip
        resume_dir = model_path.with_name(".resume")
        rows: list[dict] = []
        spent = {"rollout_seconds": 0.0, "update_seconds": 0.0, "train_seconds": 0.0}
        resumed = None
        try:
            resumed = load_resume(resume_dir, key, env, params.device)
        except (InputError, ValueError, KeyError, OSError) as e:  # broken: start afresh, as the encoders do
            print(f"discarding the broken resume folder {resume_dir}: {' '.join(str(e).split())}")
            discard_resume(resume_dir)
        if resumed is None:
            model = make_ppo(env, params)
        else:
            model, rows, spent = resumed.model, resumed.rows, resumed.spent
            if progress:
                print(f"resuming from {resume_dir} at {model.num_timesteps:,} steps")
        goal = env.observation_space.spaces.get("goal")
        bf16 = model.policy.features_extractor.dtype == torch.bfloat16
        model.maze_run = run_record(
            dataset_name, dataset.grid_size, reward, checkpoint_every, params, bf16, goal and goal.shape[0], task
        )
        setup_seconds = time.perf_counter() - t0

        t_train = time.perf_counter()

        def elapsed() -> dict:
            """Seconds spent so far, the resumed runs' included."""
            return {
                "rollout_seconds": spent["rollout_seconds"] + log.rollout_seconds,
                "update_seconds": spent["update_seconds"] + log.update_seconds,
                "train_seconds": spent["train_seconds"] + time.perf_counter() - t_train,
            }

        def write_resume():
            save_resume(resume_dir, model, env.env, log, {"fingerprint": key, "rows": rows, "spent": elapsed()})

        heldout = None
        if params.heldout_every:
            heldout = HeldoutCheck(
                dataset,
                reward,
                checkpoint_every,
                task,
                pairs,
                demos_dir,
                encoder_path,
                params.heldout_mazes,
                params.seed,
            )
        log = TrainingLog(
            rows, params.total_timesteps, params.save_every, write_resume, progress, threads,
            returns=resumed.returns if resumed else None, recent=resumed.recent if resumed else (),
            heldout=heldout, heldout_every=params.heldout_every, from_maze_0=task.start == "first",
            entropy_target=params.entropy_target, ent_coef_floor=params.ent_coef,
        )  # fmt: skip
        if resumed is not None:
            resumed.restore_random_streams()  # last: building the model and env drew from them
        remaining = params.total_timesteps - model.num_timesteps
        if remaining > 0:
            # SB3's own logger would make an empty SB3-<time> folder in the temp dir at every learn()
            model.set_logger(Logger(folder=None, output_formats=[]))
            model.learn(remaining, callback=log, log_interval=None, reset_num_timesteps=False)
        spent = elapsed()

        save_model(model, model_path)
        report_dir.mkdir(parents=True, exist_ok=True)
        write_curves(report_dir / "curves.tsv", rows)
        title = f"{dataset_name}, {reward} reward, checkpoints every {checkpoint_every}"
        curves_png(report_dir / "curves.png", rows, title)
        metrics = agent_metrics(rows, mazes.expert_length.to_numpy(), dataset, reward, checkpoint_every)
        metrics["task"] = task_figures(env.env)
        metrics["timing"] = {
            "train_seconds": round(spent["train_seconds"], 1),
            "setup_seconds": round(setup_seconds, 1),
            "rollout_seconds": round(spent["rollout_seconds"], 3),
            "update_seconds": round(spent["update_seconds"], 3),
            "steps_per_second": round(model.num_timesteps / max(spent["train_seconds"], 1e-9), 1),
            "update_threads": threads,
            "heldout_seconds": round(log.heldout_seconds, 1),
        }
        write_json(report_dir / "metrics.json", metrics)
        discard_resume(resume_dir)  # the run is complete; nothing to resume
        return metrics


def agent_metrics(rows: list[dict], expert_length: np.ndarray, dataset: DatasetParams, reward: str, every: int):
    """The final figures (the last row's window), the best over training, and the expert's and paper's."""
    last = rows[-1] if rows else dict.fromkeys(CURVE_COLUMNS)
    seen = lambda col: [r[col] for r in rows if r[col] is not None]  # noqa: E731
    steps, ckpts = seen("mean_steps_per_maze"), seen("max_checkpoint")
    # The expert over the mazes the agent gets through: 0 .. k − 1, k = the best window's mean mazes solved.
    first = expert_length[: max(1, math.ceil(max(seen("mazes_solved"), default=0)))]
    return {
        "dataset": {"grid_size": dataset.grid_size, "mazes": dataset.mazes},
        "reward": reward,
        "checkpoint_every": every,
        "timesteps": last["timesteps"],
        "episodes": last["episodes"],
        "final": {c: last[c] for c in ("mean_steps_per_maze", "max_checkpoint", "mazes_solved", "episode_return")},
        "best": {
            "mean_steps_per_maze": min(steps, default=None),
            "max_checkpoint": max(ckpts, default=None),
        },
        "expert_steps_per_maze": {
            "all_mazes": round(float(expert_length.mean()), 3),
            "first_mazes": round(float(first.mean()), 3),
        },
        "paper": paper.AGENTS.get((dataset.grid_size, every, reward)),
    }


def task_figures(env) -> dict:
    """What the task paid by in this run: τ and the shaping coefficient as used, the embedding's step scale
    they may derive from, the mazes trained on and the furthest any env entered (a MazeSequenceEnv)."""
    embedding = env.encoder is not None
    return {
        "start": env.task.start,
        "training_mazes": env.seq.num_mazes,
        "furthest_maze": int(env.episode[:, rule.FRONTIER].max()),
        "tau": env.tau if embedding else None,
        "shaping": env.shaping if embedding else None,
        "step_distance": round(env.step_distance, 6) if embedding else None,
    }


def main(argv: list[str] | None = None) -> None:
    parser = reward_parser(__doc__)
    args = parser.parse_args(argv)
    params = load_params(args.params)
    paths = DatasetPaths(args.dataset)
    metrics = run_agent(
        args.dataset,
        params.dataset(args.dataset),
        args.reward,
        params.checkpoint_every,
        params.task,
        params.agent,
        paths.demos,
        paths.encoder(args.reward) if args.reward != "sparse" else None,
        paths.agent_model(args.reward),
        paths.agent_reports(args.reward),
        progress=True,
        pairs=params.pairs,
    )
    f, b = metrics["final"], metrics["best"]
    print(
        f"{args.dataset} {args.reward}: max checkpoint {f['max_checkpoint']} (best {b['max_checkpoint']}), "
        f"steps per maze {f['mean_steps_per_maze']} (best {b['mean_steps_per_maze']}; expert "
        f"{metrics['expert_steps_per_maze']['first_mazes']}), mazes solved {f['mazes_solved']}; "
        f"{metrics['timing']['steps_per_second']:.0f} steps/s"
    )
