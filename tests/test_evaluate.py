"""Stage `evaluate`: a tiny trained agent's outputs, the metric code under the expert's own actions,
the rollout MCAP read back two ways, same params → same bytes, and models that do not fit."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from tiny import AGENT, DATASET, TASK, write_demos, write_encoder

from stages.agent.rollout import Episode
from stages.agent.train import run_agent
from stages.evaluate import (
    CONDITIONS,
    FIGURES,
    AgentModelError,
    build_conditions,
    condition_metrics,
    evaluate_agent,
    extra_steps,
    run_evaluate,
)
from stages.params import EvaluateParams, PairsParams
from stages.records import ROLLOUT, iter_mcap_images, read_mcap_frames

PAIRS = PairsParams()
EVAL = EvaluateParams(seeds=2, train_mazes=6, heldout_mazes=3, gif_mazes=2, image_tile_px=4)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Tiny demos, untrained tiny encoders and a tiny trained agent of each reward."""
    root = tmp_path_factory.mktemp("evaluate")
    demos = write_demos(root, "demos", DATASET)
    encoders = {"tdc": write_encoder(root / "tdc.pt", "tdc", 8, 8), "vae": write_encoder(root / "vae.pt", "vae", 8, 4)}
    models = {}
    for reward in ("sparse", "tdc"):
        out = root / reward
        run_agent("tiny", DATASET, reward, 4, TASK, AGENT, demos, encoders.get(reward), out / "model.zip", out / "rep")
        models[reward] = out / "model.zip"
    return demos, encoders, models


def evaluate(world, tmp_path, reward, name="run", **kw):
    demos, encoders, models = world
    out = tmp_path / name
    args = dict(dataset=DATASET, reward=reward, checkpoint_every=4, model_path=models[reward])
    args.update(kw)
    metrics = run_evaluate(
        "tiny", args["dataset"], args["reward"], args["checkpoint_every"], TASK, PAIRS, EVAL, demos,
        encoders.get(args["reward"]), args["model_path"], out / "rollouts.mcap", out / "rep",
    )  # fmt: skip
    return metrics, out


@pytest.mark.parametrize("reward", ["sparse", "tdc"])
def test_a_tiny_agent_writes_every_metric_and_its_files(world, tmp_path, reward):
    m, out = evaluate(world, tmp_path, reward)
    assert {p.name for p in (out / "rep").iterdir()} == {"metrics.json", "agent.gif"}
    assert json.loads((out / "rep/metrics.json").read_text()) == m
    assert m["heldout_seen_by_encoders"] is False and m["frames"] > 0
    assert [m[c]["mazes"] for c in CONDITIONS] == [6, 3, 3]
    by_length = m["heldout_by_length"]
    lengths = [x["expert_actions"] for x in by_length["mazes"]]
    assert len(lengths) == 3 and lengths == sorted(lengths)
    assert sum(q["solved"] for q in by_length["by_quartile"]) == m["heldout"]["deterministic"]["mazes_solved"]
    assert sum(q["mazes"] for q in by_length["by_quartile"]) == 3
    extra, train = m["train_extra_steps"], m["train"]["deterministic"]
    assert extra["mazes"] == train["mazes_solved"] == sum(extra["mazes_by_extra_steps"])
    surplus = sum(extra["agent_actions"].values()) - sum(extra["expert_actions"].values())
    assert surplus == sum(k * n for k, n in enumerate(extra["mazes_by_extra_steps"]))
    for c in CONDITIONS:
        assert set(m[c]["deterministic"]) == set(FIGURES)
        assert m[c]["sampled"]["seeds"] == 2 and set(m[c]["sampled"]) == {"seeds", *FIGURES}
        for k in ("mazes_solved", "solved_fraction"):
            assert set(m[c]["sampled"][k]) == {"mean", "std", "min", "max"}
        if reward == "sparse":  # no checkpoint pays: those figures do not apply
            assert m[c]["deterministic"]["max_checkpoint"] is None and m[c]["sampled"]["max_checkpoint"] is None
        else:
            assert m[c]["deterministic"]["max_checkpoint"] >= -1


def expert_policy(cond):
    """The expert's own actions, looked up by (maze in its sequence, step in the maze)."""
    n = len(cond.seeds)
    first = [rows.first_frame.to_numpy() for rows in cond.mazes]

    def act(obs, maze, t):
        out = np.empty(len(maze), np.int64)
        for k in range(len(maze)):
            e = k // n
            out[k] = cond.videos[e].action[first[e][maze[k]] + t[k]]
        return out

    return act


def test_the_experts_own_actions_solve_every_maze_in_its_expert_length(world):
    demos, encoders, _ = world
    conditions, seen = build_conditions(DATASET, "tdc", 4, TASK, PAIRS, EVAL, demos, encoders["tdc"])
    episodes = evaluate_agent(conditions, expert_policy)
    assert not seen
    for cond in conditions:
        for ep in episodes[cond.name]:
            lengths = cond.mazes[ep.env].expert_length.to_numpy()
            assert ep.maze_steps == lengths.tolist()  # every maze, each in exactly its expert length
            assert ep.max_checkpoint == ep.checkpoints - 1  # and every checkpoint paid
            # A frame per step and the last, and each intermediate maze's goal frame (not observed): the
            # expert video's own goal frame of that maze.
            f, video, first = ep.frames, cond.videos[ep.env], cond.mazes[ep.env].first_frame.to_numpy()
            assert len(f["obs"]) == lengths.sum() + 1 + len(lengths) - 1
            goals = np.flatnonzero(~f["observed"])
            assert np.array_equal(f["obs"][goals], video.obs[first[1:] - 1])
            assert (
                np.array_equal(f["seq_maze"][goals], np.arange(len(lengths) - 1)) and (f["action"][goals] == -1).all()
            )
            assert np.array_equal(f["obs"][-1], video.obs[-1])  # the last maze's goal ends the episode
        m = condition_metrics(episodes[cond.name], sparse=False)
        for run in (m["deterministic"], {k: v["mean"] for k, v in m["sampled"].items() if k != "seeds"}):
            assert run["solved_fraction"] == 1.0 and run["steps_ratio_to_expert"] == 1.0
            assert run["checkpoint_fraction"] == 1.0
    assert extra_steps(episodes["train"], conditions[0])["mazes_by_extra_steps"] == [6]
    # The held-out mazes come from the test split (the last 10 % of the video), none of them too short to pay.
    heldout = conditions[1].mazes
    assert [int(r.source_maze.iloc[0]) for r in heldout] == conditions[2].mazes[0].source_maze.tolist()
    assert all(r.source_maze.iloc[0] >= 27 and r.expert_length.iloc[0] >= 4 for r in heldout)


def test_the_rollouts_read_back_with_the_projects_reader_and_the_plain_mcap_reader(world, tmp_path):
    m, out = evaluate(world, tmp_path, "tdc")
    frames = read_mcap_frames(out / "rollouts.mcap", ROLLOUT)
    assert len(frames) == m["frames"] and np.array_equal(frames.index, np.arange(m["frames"]))
    assert frames.obs.shape[1:] == (8, 8, 3)
    with open(out / "rollouts.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[k]: v for k, v in summary.statistics.channel_message_counts.items()}
        messages = [json.loads(msg.data) for _, _, msg in reader.iter_messages(topics=["/agent/frame"])]
    assert counts["/agent/frame"] == m["frames"] == len(messages)
    assert {s.name for s in summary.schemas.values()} == {"rooms_maze.AgentFrame", "foxglove.CompressedImage"}
    assert {r["condition"] for r in messages} == set(CONDITIONS)
    seeds = {r["seed"] for r in messages}
    assert seeds == {None, 0, 1}  # deterministic, then the two sampling seeds
    # Images of the deterministic episodes only; each episode's last frame has no action.
    images = list(iter_mcap_images(out / "rollouts.mcap", ROLLOUT))
    assert counts["/agent/image"] == len(images) == sum(r["seed"] is None for r in messages)
    episodes = np.array([r["episode"] for r in messages])
    last = np.append(episodes[1:] != episodes[:-1], True)
    assert all(messages[i]["action"] is None for i in np.flatnonzero(last))
    observed = np.array([r["observed"] for r in messages])
    assert all(messages[i]["action"] is not None for i in np.flatnonzero(~last & observed))
    assert all(messages[i]["action"] is None for i in np.flatnonzero(~observed))


def test_same_params_give_the_same_bytes(world, tmp_path):
    a, out_a = evaluate(world, tmp_path, "tdc", name="a")
    b, out_b = evaluate(world, tmp_path, "tdc", name="b")
    for p in ("rollouts.mcap", "rep/agent.gif"):
        assert (out_a / p).read_bytes() == (out_b / p).read_bytes()
    a.pop("timing"), b.pop("timing")
    assert a == b


def test_a_model_of_another_grid_reward_or_spacing_fails_naming_the_file(world, tmp_path):
    _, _, models = world
    with pytest.raises(AgentModelError, match=r"model.zip: a model trained with grid_size 8 \(expected 16\)"):
        evaluate(
            world, tmp_path, "tdc", dataset=DATASET.model_copy(update=dict(grid_size=16, min_rooms=3, max_rooms=6))
        )
    with pytest.raises(AgentModelError, match=r"reward 'sparse' \(expected 'tdc'\)"):
        evaluate(world, tmp_path, "tdc", model_path=models["sparse"])
    with pytest.raises(AgentModelError, match=r"checkpoint_every 4 \(expected 8\)"):
        evaluate(world, tmp_path, "tdc", checkpoint_every=8)
    with pytest.raises(FileNotFoundError, match="no agent model"):
        evaluate(world, tmp_path, "tdc", model_path=tmp_path / "none.zip")


def test_extra_steps_counts_three_turns_for_the_experts_one(world):
    """A hand-made episode: the expert's actions with its first right turn made three left turns."""
    demos, encoders, _ = world
    cond = build_conditions(DATASET, "tdc", 4, TASK, PAIRS, EVAL, demos, encoders["tdc"])[0][0]
    video = cond.videos[0]
    maze = next(m for m in np.unique(video.maze_id) if (video.action[video.maze_id == m] == 1).any())
    demo = video.action[(video.maze_id == maze) & (video.action >= 0)]
    turn = int(np.flatnonzero(demo == 1)[0])
    own = np.concatenate([demo[:turn], [0, 0, 0], demo[turn + 1 :], [-1]])  # -1: the goal frame's
    frames = {"seq_maze": np.zeros(len(own), int), "maze": np.full(len(own), maze), "action": own}
    episode = Episode("train", -1, 0, [len(own) - 1], 0, 1, np.array([len(demo)]), frames)
    out = extra_steps([episode], cond)
    assert out["mazes"] == 1 and out["mazes_by_extra_steps"] == [0, 0, 1]
    assert out["agent_actions"]["left"] == out["expert_actions"].get("left", 0) + 3
    assert out["agent_actions"].get("right", 0) == out["expert_actions"]["right"] - 1
