"""Where and why a trained agent stops on its training sequence: the evidence behind a plateau.

The deterministic policy plays the evaluate stage's training sequence (`evaluate.train_mazes` mazes from
maze 0) to the end of its episode. Its last stretch without progress (no checkpoint paid, no maze solved)
starts on a frame of the expert's video; the agent follows the video from there until its first action
that is not the expert's. At that state, the divergence, the tool reads out the policy's probability of
each action, its entropy, the value V(s), and a one-step lookahead r + γ·V(s') per action. A policy that
gives the expert's action almost no probability while its own lookahead ranks it first has stopped
exploring; one whose lookahead ranks it low has not learned where it leads.

Replayed with the expert's action at its first stalls (`--assists N`), it says how many such single-state
failures stand between the agent and a checkpoint.

    python -m stages.agent.stall maze16_10k tdc --model M --encoder E [--out stall.json] [--assists 3]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO

from stages.agent.model_file import load_model, trained_task
from stages.agent.rollout import Condition, sequences_condition
from stages.atomic import write_json
from stages.errors import run_cli
from stages.params import load_params
from stages.paths import DatasetPaths
from stages.records import read_frames, read_mazes
from stages.task import MazeSequenceEnv
from stages.task.rewards import reward_encoder, reward_parser
from stages.world.batched import ACTION_NAMES
from stages.world.maze import OBJ_AGENT


def policy_readout(model: PPO, obs: dict) -> tuple[np.ndarray, float]:
    """The policy's action probabilities and V(s) at one observation (a batch of one)."""
    with torch.no_grad():
        obs_t, _ = model.policy.obs_to_tensor(obs)
        probs = model.policy.get_distribution(obs_t).distribution.probs.float().cpu().numpy()[0]
        value = float(model.policy.predict_values(obs_t).float()[0, 0])
    return probs, value


def lookahead(model: PPO, env: MazeSequenceEnv, gamma: float) -> np.ndarray:
    """r + γ·V(s') of each of the policy's actions from the env's present state (0 after a termination);
    the state is kept."""
    state, out = env.get_state(), np.zeros(env.single_action_space.n)
    for a in range(len(out)):
        env.set_state(state)
        obs, reward, terminated, _, _ = env.step(np.array([a]))
        out[a] = float(reward[0]) + (0.0 if terminated[0] else gamma * policy_readout(model, obs)[1])
    env.set_state(state)
    return out


def pose(grid: np.ndarray) -> list[int]:
    """The agent's x, y and direction in one frame."""
    ((x, y),) = np.argwhere(grid[..., 0] == OBJ_AGENT)
    return [int(x), int(y), int(grid[x, y, 2])]


def frame_after(env: MazeSequenceEnv, first_frame: np.ndarray, paid: int, solved: int, frame: int) -> int:
    """The video frame the agent stands on after its step from video frame `frame` (paid and solved as they
    were before it): the new maze's start once it solves one, else the checkpoint it was paid, else the next
    frame (it took the expert's action)."""
    if env.solved[0] > solved:
        return int(first_frame[env.maze[0]])
    return int(env.seq.checkpoint_frame[env.last_paid[0]]) if env.last_paid[0] > paid else frame + 1


def play(model: PPO, cond: Condition, obs: dict, frame: int, max_steps: int) -> dict:
    """Deterministic play of the condition's first sub-env from its present state (`obs`, on video frame
    `frame`) to its episode's end: progress, the last stretch without it, and where that stretch left the
    expert's path (obs, env state, step, video frame)."""
    env, video, first_frame = cond.envs[0], cond.videos[0], cond.mazes[0].first_frame.to_numpy()
    world = env.world_actions(np.arange(env.single_action_space.n))  # the world's action of each of the policy's
    paid, solved, steps, end = int(env.last_paid[0]), int(env.solved[0]), 0, "step limit"
    stretch_start, visited, divergence = 0, {obs["grid"][0].tobytes()}, None
    while steps < max_steps:
        probs, _ = policy_readout(model, obs)
        action = int(probs.argmax())
        if divergence is None:  # still on the video's path: frame `frame` is the agent's state
            if world[action] == video.action[frame]:
                frame += 1
            else:
                divergence = (obs, env.get_state(), steps, frame)
        obs, _, terminated, truncated, _ = env.step(np.array([action]))
        steps += 1
        if terminated[0] or truncated[0]:
            end = "terminated" if terminated[0] else "time limit"
            break
        if int(env.solved[0]) > solved or int(env.last_paid[0]) > paid:  # progress: a new stretch
            frame = frame_after(env, first_frame, paid, solved, frame)
            paid, solved = int(env.last_paid[0]), int(env.solved[0])
            stretch_start, visited, divergence = steps, set(), None
        visited.add(obs["grid"][0].tobytes())
    if divergence is None:  # it never left the path (the episode ended on it)
        divergence = (obs, env.get_state(), steps, frame)
    return {"paid": paid, "solved": solved, "steps": steps, "end": end, "stretch_start": stretch_start,
            "visited": len(visited), "divergence": divergence}  # fmt: skip


def expert_action(world: np.ndarray, video, frame: int) -> int | None:
    """The policy's number of the expert's action at video frame `frame`; None where it has none (the last
    frame) or the policy cannot take it."""
    mine = np.flatnonzero(world == video.action[frame])
    return int(mine[0]) if len(mine) else None


def assisted(
    model: PPO, cond: Condition, assists: int, max_steps: int = 100_000, first: dict | None = None
) -> list[int]:
    """The last checkpoint the deterministic policy pays from maze 0 when the expert's action replaces its
    own where it leaves the path at its first k stalls, k = 0..assists: how many single-state failures
    stand between the agent and a checkpoint. `first`: the unassisted play from maze 0, where one was made."""
    env, video, first_frame = cond.envs[0], cond.videos[0], cond.mazes[0].first_frame.to_numpy()
    world = env.world_actions(np.arange(env.single_action_space.n))
    if first is None:
        first = play(model, cond, env.reset()[0], 0, max_steps)
    run, reached = first, [first["paid"]]
    while len(reached) <= assists:
        _, state, _, at_frame = run["divergence"]
        expert = expert_action(world, video, at_frame)
        if run["end"] == "step limit" or expert is None:
            break
        env.set_state(state)
        paid, solved = int(env.last_paid[0]), int(env.solved[0])
        obs, _, terminated, truncated, _ = env.step(np.array([expert]))
        if terminated[0] or truncated[0]:
            break
        run = play(model, cond, obs, frame_after(env, first_frame, paid, solved, at_frame), max_steps)
        reached.append(run["paid"])
    return reached


def diagnose(model: PPO, cond: Condition, gamma: float, max_steps: int = 100_000, assists: int | None = None) -> dict:
    """Play the condition's first sequence deterministically to its episode's end (one sub-env); its last
    stretch without progress, and the policy's readout where that stretch leaves the expert's path; with
    `assists`, the same play assisted (`assisted`, from this play on)."""
    env, video = cond.envs[0], cond.videos[0]
    world = env.world_actions(np.arange(env.single_action_space.n))
    obs, _ = env.reset()
    run = play(model, cond, obs, 0, max_steps)
    steps, stretch_start = run["steps"], run["stretch_start"]
    at_obs, at_state, at_step, at_frame = run["divergence"]
    env.set_state(at_state)
    probs, value = policy_readout(model, at_obs)
    ahead = lookahead(model, env, gamma)
    heading = int(env.pointer[0]) if env._embedding and env.pointer[0] < env.seq.num_checkpoints else None
    expert = expert_action(world, video, at_frame)
    named = lambda v: {ACTION_NAMES[w]: float(f"{v[a]:.3g}") for a, w in enumerate(world)}  # noqa: E731
    out = {
        "mazes_solved": run["solved"], "last_checkpoint_paid": run["paid"],
        "checkpoints": int(env.seq.num_checkpoints), "episode_end": run["end"], "episode_steps": steps,
        "stall": {
            "maze": int(env.maze[0]), "from_step": stretch_start, "steps": steps - stretch_start,
            "states_visited": run["visited"],
            "heading_to_checkpoint": heading,
            "checkpoint_maze": int(env.seq.checkpoint_maze[heading]) if heading is not None else None,
            "checkpoint_pose": pose(env.seq.checkpoint_obs[heading]) if heading is not None else None,
        },
        "divergence": {
            "step": at_step, "steps_on_path": at_step - stretch_start, "video_frame": int(at_frame),
            "pose": pose(at_obs["grid"][0]),
            "expert_action": ACTION_NAMES[world[expert]] if expert is not None else None,
            "policy": named(probs), "entropy": round(float(-(probs * np.log(np.maximum(probs, 1e-30))).sum()), 4),
            "value": round(value, 6), "lookahead": named(ahead),
        },
    }  # fmt: skip
    if expert is not None:
        out["divergence"]["expert_action_rank"] = {
            "policy": int((probs > probs[expert]).sum()) + 1,
            "lookahead": int((ahead > ahead[expert]).sum()) + 1,
        }
    if assists is not None:
        out["assisted"] = assisted(model, cond, assists, max_steps, first=run)
    return out


def summary(d: dict) -> str:
    """One paragraph a reader can act on."""
    s, v = d["stall"], d["divergence"]
    text = (f"solved {d['mazes_solved']} mazes, last checkpoint paid {d['last_checkpoint_paid']} of "
            f"{d['checkpoints']}; then {s['steps']} steps in maze {s['maze']} ({d['episode_end']}) over "
            f"{s['states_visited']} states")  # fmt: skip
    if s["heading_to_checkpoint"] is not None:
        text += (f", heading to checkpoint {s['heading_to_checkpoint']} (maze {s['checkpoint_maze']}, "
                 f"pose {s['checkpoint_pose']})")  # fmt: skip
    text += (f".\nleaves the expert's path after {v['steps_on_path']} of those steps, at pose {v['pose']} "
             f"(video frame {v['video_frame']}):\npolicy  {v['policy']}  entropy {v['entropy']}, V {v['value']}"
             f"\nr+γV'   {v['lookahead']}")  # fmt: skip
    if "expert_action_rank" in v:
        r = v["expert_action_rank"]
        text += (f"\nthe expert's action {v['expert_action']!r}: rank {r['policy']} by the policy, "
                 f"{r['lookahead']} by the lookahead")  # fmt: skip
    if "assisted" in d:
        text += f"\nthe last checkpoint paid with the expert's action at its first 0, 1, … stalls: {d['assisted']}"
    return text


def main(argv: list[str] | None = None) -> None:
    parser = reward_parser(__doc__)
    parser.add_argument("--model", type=Path, help="a model.zip (default: the agent stage's)")
    parser.add_argument("--encoder", type=Path, help="the encoder it was trained with (default: the stage's)")
    parser.add_argument("--out", type=Path, help="also write the readout here as JSON")
    parser.add_argument("--assists", type=int, default=3, help="replay with the expert's action at up to N stalls")
    args = parser.parse_args(argv)
    if args.assists < 0:
        parser.error(f"--assists must be 0 or more, not {args.assists}")
    params = load_params(args.params)
    paths = DatasetPaths(args.dataset)
    dataset = params.dataset(args.dataset)
    model_path = args.model or paths.agent_model(args.reward)
    model = load_model(model_path, device="cpu", expect={"grid_size": dataset.grid_size, "reward": args.reward,
                                                         "checkpoint_every": params.checkpoint_every})  # fmt: skip
    task = trained_task(params.task, model.maze_run)
    frames, mazes = read_frames(paths.demos / "frames.parquet"), read_mazes(paths.demos / "mazes.parquet")
    encoder_path = args.encoder or (paths.encoder(args.reward) if args.reward != "sparse" else None)
    cond = sequences_condition(
        "train", frames, mazes, [np.arange(min(params.evaluate.train_mazes, len(mazes)))], dataset,
        params.checkpoint_every, task, reward_encoder(dataset, args.reward, encoder_path), [-1], where=str(paths.demos),
    )  # fmt: skip
    torch.set_num_threads(1)
    out = {"dataset": args.dataset, "reward": args.reward, "model": str(model_path),
           **diagnose(model, cond, params.agent.gamma, assists=args.assists)}  # fmt: skip
    print(summary(out))
    if args.out:
        write_json(args.out, out)


if __name__ == "__main__":
    run_cli(main)
