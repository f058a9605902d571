"""The stall readout (stages/agent/stall.py) of a tiny trained agent: consistent with its own episode,
the video it follows and the env it plays, which the lookahead leaves as it found it."""

import numpy as np
import pytest
from tiny import AGENT, DATASET, TASK, write_demos, write_encoder

from stages.agent.model_file import load_model
from stages.agent.rollout import sequences_condition
from stages.agent.stall import assisted, diagnose, lookahead, policy_readout, summary
from stages.agent.train import run_agent
from stages.records import read_frames, read_mazes
from stages.task.rewards import reward_encoder
from stages.world.batched import ACTION_NAMES
from stages.world.maze import OBJ_AGENT


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("stall")
    demos = write_demos(root, "demos", DATASET)
    encoder = write_encoder(root / "tdc.pt", "tdc", 8, 8)
    run_agent("tiny", DATASET, "tdc", 4, TASK, AGENT, demos, encoder, root / "model.zip", root / "rep")
    frames, mazes = read_frames(demos / "frames.parquet"), read_mazes(demos / "mazes.parquet")
    enc = reward_encoder(DATASET, "tdc", encoder)
    make = lambda: sequences_condition("train", frames, mazes, [np.arange(6)], DATASET, 4, TASK, enc, [-1])  # noqa: E731
    return load_model(root / "model.zip"), make


def test_the_readout_agrees_with_the_episode_and_the_video(tiny):
    model, make = tiny
    cond = make()
    d = diagnose(model, cond, gamma=0.99)
    s, v = d["stall"], d["divergence"]
    assert d["episode_end"] in ("terminated", "time limit")
    assert s["from_step"] + s["steps"] == d["episode_steps"] and s["states_visited"] >= 1
    if d["episode_end"] == "time limit":  # the stall is what the time limit cut off
        assert s["steps"] == TASK.time_limit
    assert s["from_step"] <= v["step"] <= d["episode_steps"] and v["steps_on_path"] == v["step"] - s["from_step"]
    assert set(v["policy"]) == set(v["lookahead"]) == set(ACTION_NAMES)
    assert abs(sum(v["policy"].values()) - 1) < 1e-2 and 0 <= v["entropy"] <= np.log(len(ACTION_NAMES)) + 1e-6
    # The divergence is on the video: the agent stands where its frame shows it, and takes another action.
    video = cond.videos[0]
    x, y, direction = v["pose"]
    grid = video.obs[v["video_frame"]]
    assert grid[x, y, 0] == OBJ_AGENT and grid[x, y, 2] == direction
    action = int(video.action[v["video_frame"]])
    assert v["expert_action"] == (ACTION_NAMES[action] if action >= 0 else None)
    if action >= 0 and v["step"] < d["episode_steps"]:
        assert max(v["policy"], key=v["policy"].get) != v["expert_action"]
    assert summary(d).startswith(f"solved {d['mazes_solved']} mazes")


def test_the_lookahead_is_reward_plus_discounted_value_and_keeps_the_state(tiny):
    model, make = tiny
    env = make().envs[0]
    obs, _ = env.reset()
    seq, video = env.seq, make().videos[0]
    # Walk the expert's actions to one step before checkpoint 0: its action there pays 1.
    frame = int(seq.checkpoint_frame[0])
    for f in range(frame - 1):
        obs, *_ = env.step(np.array([int(video.action[f])]))
    before = env.get_state()
    ahead = lookahead(model, env, gamma=0.5)
    after = env.get_state()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    for a in range(len(ACTION_NAMES)):
        env.set_state(before)
        nxt, reward, terminated, _, _ = env.step(np.array([a]))
        expected = float(reward[0]) + (0.0 if terminated[0] else 0.5 * policy_readout(model, nxt)[1])
        assert ahead[a] == pytest.approx(expected, abs=1e-6)
        if a == int(video.action[frame - 1]):
            assert reward[0] == 1.0  # the expert's action reaches the checkpoint


def test_assists_replay_from_the_stall_and_carry_the_agent_to_the_last_checkpoint(tiny):
    model, make = tiny
    unassisted = diagnose(model, make(), gamma=0.99)["last_checkpoint_paid"]
    cond = make()
    reached = assisted(model, cond, 1000)
    assert reached[0] == unassisted and reached == sorted(reached)
    # Each assist takes the expert's step where the policy leaves the path: enough of them walk the video.
    assert reached[-1] == cond.envs[0].seq.num_checkpoints - 1 and len(reached) <= 1001
    assert assisted(model, make(), 2) == reached[:3]
