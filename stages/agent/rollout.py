"""The policy played on maze sequences: what the evaluate stage and the training log's held-out curve share.

A `Condition` is a set of sequences (each its own `MazeSequenceEnv`, one sub-env per sampler) played
in lockstep to the end of each sub-env's first episode (`play`), every frame recorded; `run_figures`
sums a run's episodes up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from stable_baselines3 import PPO

from stages.params import DatasetParams, PairsParams, TaskParams
from stages.records import Frames, select_mazes, split_ranges
from stages.task import MazeSequence, MazeSequenceEnv
from stages.task.cache import Encoder
from stages.task.rewards import task_env
from stages.world.maze import COLOR_RED, DIR_TO_VEC, DOOR_OPEN, OBJ_AGENT, OBJ_DOOR, OBJ_EMPTY

#: The conditions the evaluate stage plays (stages/evaluate.py); a sampler's stream is keyed by its index.
CONDITIONS = ("train", "heldout", "heldout_sequence")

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
    #: last frame), checkpoint (the one it heads to, −1 none), reward, observed (False: an intermediate
    #: maze's goal frame, which the env replaces by the next maze's start)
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


def sequences_condition(
    name: str, frames: Frames, mazes, id_lists: list, dataset: DatasetParams, checkpoint_every: int,
    task: TaskParams, encoder: Encoder | None, seeds: list[int], maze_step_limit: int | None = None, where: str = "",
) -> Condition:  # fmt: skip
    """A condition of one sequence per list of maze ids (each played from its first maze), the task as
    training builds it; `where` names the demos in errors."""
    task = task.model_copy(update={"start": "first"})
    envs, videos, rows = [], [], []
    for ids in id_lists:
        video, maze_rows = select_mazes(frames, mazes, ids)
        seq = MazeSequence.from_frames(video, maze_rows, dataset.grid_size, checkpoint_every, where,
                                       task.goal_checkpoints)  # fmt: skip
        envs.append(task_env(seq, encoder, task, len(seeds)))
        videos.append(video)
        rows.append(maze_rows)
    return Condition(name, envs, videos, rows, seeds, maze_step_limit)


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
    goals: list[list[dict[int, np.ndarray]]] = [[{} for _ in range(n)] for _ in envs]  # step → goal frame
    while any(a.any() for a in active):
        batch = {k: np.concatenate([o[k] for o in obs]) for k in obs[0]}
        actions = policy(batch, np.concatenate([e.maze for e in envs]), np.concatenate(t)).reshape(len(envs), n)
        for e, env in enumerate(envs):
            if not active[e].any():
                continue
            maze, solved, toward = env.maze.copy(), env.solved.copy(), heading(env)
            new_obs, reward, terminated, truncated, info = env.step(actions[e])
            log[e].append({"obs": obs[e]["grid"], "maze": maze, "t": t[e], "action": env.world_actions(actions[e]),
                           "reward": reward, "checkpoint": toward})  # fmt: skip
            for i in np.flatnonzero(active[e] & (env.solved > solved)):
                steps[e][i].append(int(t[e][i]) + 1)
                goals[e][i][len(log[e]) - 1] = goal_frame(obs[e]["grid"][i], env.seq.start_obs[maze[i]])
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
            rows, heads = [], [r["checkpoint"][i] for r in log[e][1:end]] + [last["checkpoint"]]
            for k, r in enumerate(log[e][:end]):
                rows.append((r["obs"][i], r["maze"][i], r["t"][i], r["action"][i], r["checkpoint"][i], r["reward"][i],
                             True))  # fmt: skip
                goal = goals[e][i].get(k)  # a maze's goal: shown, not observed (but the last, the episode's end)
                if goal is not None and not (k == end - 1 and np.array_equal(goal, last["obs"])):
                    rows.append((goal, r["maze"][i], r["t"][i] + 1, -1, heads[k], 0.0, False))
            rows.append((last["obs"], last["maze"], last["t"], -1, last["checkpoint"], 0.0, True))
            obs_, seq_maze, t_, action, checkpoint, reward, observed = zip(*rows)
            frames = {
                "obs": np.stack(obs_), "seq_maze": np.array(seq_maze), "t": np.array(t_), "action": np.array(action),
                "checkpoint": np.array(checkpoint), "reward": np.array(reward, np.float32),
                "observed": np.array(observed),
            }  # fmt: skip
            frames["maze"] = source[frames["seq_maze"]]
            episodes.append(Episode(cond.name, seed, e, steps[e][i], int(last["paid"]), env.seq.num_checkpoints,
                                    cond.mazes[e].expert_length.to_numpy(), frames))  # fmt: skip
    return episodes


def goal_frame(before: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The frame of the agent on the goal it has just stepped onto (the env shows the next maze's start
    instead): `before`, the frame it stepped from, with the agent one cell ahead; the cell it left as in
    its maze's start frame `start` (a door there open, as the agent stood in it; its start cell floor)."""
    out = before.copy()
    ((x, y),) = np.argwhere(before[..., 0] == OBJ_AGENT)
    d = int(before[x, y, 2])
    gx, gy = np.array((x, y)) + DIR_TO_VEC[d]
    left = start[x, y]
    if left[0] == OBJ_AGENT:
        left = (OBJ_EMPTY, 0, 0)
    elif left[0] == OBJ_DOOR:
        left = (OBJ_DOOR, left[1], DOOR_OPEN)
    out[x, y] = left
    out[gx, gy] = (OBJ_AGENT, COLOR_RED, d)
    return out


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
