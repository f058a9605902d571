"""The task's options beyond the paper's rule (issue 23): random starts within the train split, frontier
starts (issue 22), the soft-order window, τ from the embedding's step scale, unit embeddings,
potential-based shaping, the agent's own φ(s) and its previous action in the observation, the held-out
curve the agent stage logs; and the maze action set."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tiny import write_encoder

from stages.agent.train import HeldoutCheck, make_env, run_agent, training_mazes
from stages.params import AgentParams, PairsParams, ParamsError, PolicyParams, TaskParams
from stages.records import read_mazes, split_ranges
from stages.task import MazeSequence, MazeSequenceEnv
from stages.task.rule import FRONTIER, matched, start_maze
from stages.world.batched import ACTION_NAMES, ACTION_SETS, TOGGLE

#: A split of the tiny 8×8 demos' 6 mazes that leaves test mazes: 3 train, 1 val, 2 test.
PAIRS = PairsParams(fractions={"train": 0.5, "val": 0.2, "test": 0.3})
TINY = AgentParams(
    datasets=["tiny8"], total_timesteps=128, n_envs=2, n_steps=32, n_minibatches=2, n_epochs=1, save_every=1,
    heldout_every=1, heldout_mazes=2, policy=PolicyParams(channels=[4, 8], hidden=16, goal_features=8, net_arch=[16]),
)  # fmt: skip
DONE = ACTION_NAMES.index("done")  # minigrid's no-op


def exact(frames):
    return frames.reshape(len(frames), -1).astype(np.float32)


@pytest.fixture(scope="module")
def tiny8(demos_dirs, tmp_path_factory):
    ds, demos = demos_dirs[8]
    return ds, demos, write_encoder(tmp_path_factory.mktemp("enc") / "tdc.pt", "tdc", 8, 8)


def test_the_start_draw_is_uniform_and_a_pure_function_of_its_inputs():
    draws = np.array([start_maze(7, env, k, 10) for env in range(4) for k in range(2500)])
    assert draws.min() == 0 and draws.max() == 9
    counts = np.bincount(draws, minlength=10)
    assert counts.min() > 850 and counts.max() < 1150  # 10 000 draws, 1 000 expected each
    assert [start_maze(7, 1, 3, 10) for _ in range(3)] == [start_maze(7, 1, 3, 10)] * 3
    assert len({start_maze(s, 0, 0, 1000) for s in range(50)}) > 40  # the seed moves the draws


def test_random_starts_train_on_the_train_split_alone(tiny8):
    ds, demos, encoder = tiny8
    mazes = read_mazes(demos / "mazes.parquet")
    split = split_ranges(mazes.first_frame.to_numpy(), int((mazes.prefix_length + mazes.expert_length + 1).sum()),
                         PAIRS)  # fmt: skip
    task = TaskParams(start="random", time_limit=5)
    assert training_mazes(task, PAIRS, mazes) == split["train"].maze_hi == 3
    assert training_mazes(TaskParams(), PAIRS, mazes) is None  # the paper's: the whole video from maze 0
    with pytest.raises(ParamsError, match="needs pairs.split = 'maze'"):
        training_mazes(task, PairsParams(split="video"), mazes)
    env = make_env(ds, "tdc", 4, task, 4, demos, encoder, pairs=PAIRS).env
    assert env.seq.num_mazes == 3
    env.reset(seed=5)
    first = env.maze.copy()
    starts, seen = set(), set()
    rng = np.random.default_rng(0)
    for _ in range(400):
        ended = env._autoreset.copy()
        env.step(rng.integers(0, 7, size=4))
        starts.update(env.maze[ended].tolist())  # the maze a restarted env begins at
        seen.update(env.maze.tolist())
    assert starts == {0, 1, 2} and seen <= {0, 1, 2}  # every train maze begins episodes; no other is reached
    again = make_env(ds, "tdc", 4, task, 4, demos, encoder, pairs=PAIRS).env
    again.reset(seed=5)
    np.testing.assert_array_equal(again.maze, first)  # the seed decides the draws


def test_frontier_starts_draw_from_maze_0_to_the_furthest_maze_entered(demos_dirs):
    ds, demos = demos_dirs[8]
    mazes = read_mazes(demos / "mazes.parquet")
    walk = int((mazes.prefix_length + mazes.expert_length).max())  # no maze's video takes longer
    task = TaskParams(start="frontier", time_limit=walk)
    assert training_mazes(task, PAIRS, mazes) is None  # the whole video, as the paper

    def starts(seed: int) -> tuple[list[int], int]:
        env = make_env(ds, "sparse", 4, task, 1, demos, None).env
        env.reset(seed=seed)
        assert env.maze[0] == 0  # nothing entered yet: the paper's start
        for action in env.seq.expert_actions:  # the video's own actions walk it through mazes 0, 1, 2
            if env.maze[0] == 3:
                break
            env.step(np.array([action]))
        begun = []
        for _ in range(60 * walk):  # then it stands still: every episode ends at the time limit where it began
            restarting = bool(env._autoreset[0])
            env.step(np.array([DONE]))
            if restarting:
                begun.append(int(env.maze[0]))
        return begun, int(env.episode[0, FRONTIER])

    begun, frontier = starts(seed=3)
    assert frontier == 3 and set(begun) == {0, 1, 2, 3}  # never beyond the furthest maze entered
    assert starts(seed=3)[0] == begun and starts(seed=4)[0] != begun  # the seed decides the draws


def test_a_frontier_run_trains_on_the_whole_video_and_logs_no_figure_11_checkpoint(tiny8, tmp_path):
    ds, demos, encoder = tiny8
    task = TaskParams(start="frontier", time_limit=5)
    m = run_agent("tiny8", ds, "tdc", 4, task, TINY, demos, encoder, tmp_path / "model.zip", tmp_path / "rep")
    assert m["task"]["start"] == "frontier" and m["task"]["training_mazes"] == 6  # all of the tiny video's mazes
    assert 0 <= m["task"]["furthest_maze"] < 6
    assert m["best"]["max_checkpoint"] is None  # an index from wherever an episode began: not Figure 11's


def test_the_window_pays_the_first_match_among_the_next_checkpoints():
    emb = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [0, 0]], np.float32)  # 4 checkpoints, then the zero row
    at = lambda x: np.array([x, 0], np.float32)  # noqa: E731
    assert matched(at(2), emb, 0, 1, 0.01) == -1  # the paper's rule: the next checkpoint only
    assert matched(at(2), emb, 0, 3, 0.01) == 2
    assert matched(at(3), emb, 0, 3, 0.01) == -1  # beyond the window
    assert matched(at(0), emb, 3, 5, 0.01) == -1  # the zero row past the end never pays
    assert matched(at(1.05), emb, 1, 2, 0.01) == 1  # within τ = 0.1


def test_tau_fraction_and_unit_embeddings(demos_dirs):
    _, demos = demos_dirs[8]
    seq = MazeSequence.from_demos(demos, 8, 4)
    env = MazeSequenceEnv(seq, 1, "embedding", exact, TaskParams(embedding_norm="unit", tau_fraction=0.5))
    np.testing.assert_allclose(np.linalg.norm(env.checkpoint_emb[:-1], axis=1), 1, atol=1e-6)
    a, b = env.encoder(seq.consecutive_obs[:, 0]), env.encoder(seq.consecutive_obs[:, 1])
    assert env.step_distance == pytest.approx(float(np.median(np.linalg.norm(a - b, axis=1))))
    assert env.tau == pytest.approx(0.5 * env.step_distance) and 0 < env.tau < 1
    raw = exact(seq.checkpoint_obs)
    centred = raw - raw.mean(axis=0)
    np.testing.assert_allclose(env.checkpoint_emb[:-1], centred / np.linalg.norm(centred, axis=1, keepdims=True),
                               atol=1e-6)  # fmt: skip
    env.reset()
    env.step(np.array([2]))
    np.testing.assert_allclose(np.linalg.norm(env.state_embeddings(), axis=1), 1, atol=1e-6)


def test_shaping_telescopes_over_an_episode(demos_dirs):
    """With γ = 1 the shaping terms of an episode sum to Φ(end) − Φ(start) = −Φ(start) (Φ = 0 once
    terminated): the expert's return is its checkpoints plus exactly that."""
    _, demos = demos_dirs[8]
    seq = MazeSequence.from_demos(demos, 8, 4)
    plain = MazeSequenceEnv(seq, 1, "embedding", exact, TaskParams())
    shaped = MazeSequenceEnv(seq, 1, "embedding", exact, TaskParams(shaping=0.5), gamma=1.0)
    plain.reset(), shaped.reset()
    start = shaped._potential[0]
    assert start < 0
    total, base = 0.0, 0.0
    for a in seq.expert_actions:
        base += plain.step(np.array([a]))[1][0]
        _, r, term, _, _ = shaped.step(np.array([a]))
        total += r[0]
    assert term[0] and base == seq.num_checkpoints
    assert total == pytest.approx(base - 0.5 * start, abs=1e-6)


def test_shaping_per_step_is_shaping_in_the_encoders_step_scale(demos_dirs):
    """`shaping_per_step: x` pays as `shaping: x / step_distance`, step for step; both at once, or either
    with the sparse reward, is an error that names the keys."""
    _, demos = demos_dirs[8]
    seq = MazeSequence.from_demos(demos, 8, 4)
    per_step = MazeSequenceEnv(seq, 1, "embedding", exact, TaskParams(shaping_per_step=0.1))
    assert per_step.shaping == 0.1 / per_step.step_distance and per_step.shaping > 0
    given = MazeSequenceEnv(seq, 1, "embedding", exact, TaskParams(shaping=per_step.shaping))
    per_step.reset(), given.reset()
    for a in seq.expert_actions[:40]:
        np.testing.assert_array_equal(per_step.step(np.array([a]))[1], given.step(np.array([a]))[1])
    with pytest.raises(ValueError, match="task.shaping = 0.5 and task.shaping_per_step = 0.1: give one"):
        TaskParams(shaping=0.5, shaping_per_step=0.1)
    with pytest.raises(ValueError, match="task.shaping_per_step.*need checkpoints"):
        MazeSequenceEnv(seq, 1, "sparse", task=TaskParams(shaping_per_step=0.1))
    flat = lambda frames: np.zeros((len(frames), 2), np.float32)  # noqa: E731  (every frame one point)
    with pytest.raises(ValueError, match="task.shaping_per_step: the step distance it scales by is 0.0"):
        MazeSequenceEnv(seq, 1, "embedding", flat, TaskParams(shaping_per_step=0.1))


def test_the_policy_sees_its_own_embedding_when_asked(tiny8, tmp_path):
    ds, demos, encoder = tiny8
    task = TaskParams(observe_state=True, time_limit=10)
    env = make_env(ds, "tdc", 4, task, 2, demos, encoder, pairs=PAIRS)
    obs = env.reset()
    assert set(obs) == {"grid", "goal", "state"} and obs["state"].shape == obs["goal"].shape
    np.testing.assert_array_equal(obs["state"], env.env.state_embeddings())
    with pytest.raises(ValueError, match="need checkpoints"):
        make_env(ds, "sparse", 4, task, 2, demos, None)
    m = run_agent("tiny8", ds, "tdc", 4, task, TINY, demos, encoder, tmp_path / "model.zip", tmp_path / "rep",
                  pairs=PAIRS)  # fmt: skip
    assert m["task"]["start"] == "first" and m["timesteps"] == 128


def test_the_policy_sees_the_next_checkpoints_frame_when_asked(tiny8, tmp_path):
    import torch

    from stages.agent.model_file import read_run_record

    ds, demos, encoder = tiny8
    task = TaskParams(goal_frame=True, time_limit=10)
    env = make_env(ds, "tdc", 4, task, 2, demos, encoder, pairs=PAIRS)
    obs = env.reset()
    frames = env.env.seq.checkpoint_obs
    assert set(obs) == {"grid", "goal", "goal_frame"} and obs["goal_frame"].shape == (2, 8, 8, 3)
    np.testing.assert_array_equal(obs["goal_frame"], frames[env.env.pointer])
    for a in env.env.seq.expert_actions[:9]:  # past two checkpoints: the frame follows the pointer
        obs, *_ = env.step(np.array([a, a]))
    assert (env.env.pointer == 2).all()
    np.testing.assert_array_equal(obs["goal_frame"], frames[[2, 2]])
    with pytest.raises(ValueError, match="need checkpoints"):
        make_env(ds, "sparse", 4, task, 2, demos, None)
    m = run_agent("tiny8", ds, "tdc", 4, task, TINY, demos, encoder, tmp_path / "model.zip", tmp_path / "rep",
                  pairs=PAIRS)  # fmt: skip
    assert m["timesteps"] == 128 and read_run_record(tmp_path / "model.zip")["goal_frame"] is True
    from stages.agent.model_file import load_model

    model = load_model(tmp_path / "model.zip")
    obs_t, _ = model.policy.obs_to_tensor(env.reset())
    moved = {**obs_t, "goal_frame": obs_t["goal_frame"].flip(2)}
    with torch.no_grad():
        extract = model.policy.features_extractor
        assert not torch.allclose(extract(obs_t), extract(moved))  # the frame reaches the features


def test_the_policy_sees_its_previous_action_when_asked(tiny8, tmp_path):
    import torch

    from stages.agent.model_file import load_model, read_run_record, trained_task

    ds, demos, encoder = tiny8
    task = TaskParams(observe_action=True, actions="maze", time_limit=3)
    env = make_env(ds, "sparse", 4, task, 2, demos, None).env  # either reward: sparse too
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"grid", "action"} and obs["action"].shape == (2, 4) and not obs["action"].any()
    obs, *_ = env.step(np.array([1, 3]))  # the policy's action numbers (maze set), not the world's
    np.testing.assert_array_equal(obs["action"], np.eye(4, dtype=np.float32)[[1, 3]])
    for _ in range(2):  # no progress: the time limit ends the episode, and the next step begins one
        obs, _, _, truncated, _ = env.step(np.array([0, 0]))
    assert truncated.all() and obs["action"].any()
    obs, *_ = env.step(np.array([2, 2]))  # the restart: the agent is back at a maze's start
    assert not obs["action"].any()
    state = env.get_state()
    env.step(np.array([1, 1]))
    env.set_state(state)  # resume files carry it
    np.testing.assert_array_equal(env._last_action, [-1, -1])
    m = run_agent("tiny8", ds, "tdc", 4, TaskParams(observe_action=True, time_limit=10), TINY, demos, encoder,
                  tmp_path / "model.zip", tmp_path / "rep", pairs=PAIRS)  # fmt: skip
    assert m["timesteps"] == 128 and read_run_record(tmp_path / "model.zip")["observe_action"] is True
    model = load_model(tmp_path / "model.zip")
    assert trained_task(TaskParams(), model.maze_run).observe_action  # evaluate plays it as it was trained
    played = make_env(ds, "tdc", 4, TaskParams(observe_action=True, time_limit=10), 1, demos, encoder).env
    obs_t, _ = model.policy.obs_to_tensor(played.step(np.array([2]))[0])
    extract = model.policy.features_extractor
    with torch.no_grad():
        features = extract(obs_t)
        assert features.shape[1] == 16 + 8 + 7  # grid, goal, then the action one-hot as it is
        torch.testing.assert_close(features[:, -7:], obs_t["action"])
        assert not torch.allclose(features, extract({**obs_t, "action": obs_t["action"].roll(1, 1)}))


def test_a_model_is_evaluated_under_the_reward_rule_it_was_trained_with(tiny8, tmp_path):
    from stages.agent.model_file import AgentModelError, read_run_record, run_record, trained_task

    ds, demos, encoder = tiny8
    task = TaskParams(window=2, embedding_norm="unit", time_limit=10, start="random")
    run_agent("tiny8", ds, "tdc", 4, task, TINY, demos, encoder, tmp_path / "model.zip", tmp_path / "rep",
              pairs=PAIRS)  # fmt: skip
    run = read_run_record(tmp_path / "model.zip")
    assert run["task"] == {"window": 2, "embedding_norm": "unit", "time_limit": 10}  # the rule; not where it starts
    played = trained_task(TaskParams(window=5, tau=3.0), run)  # params.yaml says otherwise: the model's rule wins
    assert (played.window, played.embedding_norm, played.time_limit, played.tau) == (2, "unit", 10, 1e-6)
    shaped = trained_task(TaskParams(shaping=0.5), {**run, "task": {"shaping_per_step": 0.1}})
    assert (shaped.shaping, shaped.shaping_per_step) == (0.0, 0.1)  # not both: the record's options, defaults else
    assert "task" not in run_record("tiny8", 8, "tdc", 4, TINY, False, 8, TaskParams())  # the paper's: as before
    for bad in ({"window": 0}, {"start": "random"}, ["window"]):
        with pytest.raises(AgentModelError, match="task record"):
            trained_task(TaskParams(), {**run, "task": bad})


def test_the_agent_logs_its_held_out_share(tiny8, tmp_path):
    ds, demos, encoder = tiny8
    check = HeldoutCheck(ds, "tdc", 4, TaskParams(time_limit=5), PAIRS, demos, encoder, 2)
    assert [len(e.seq.start_obs) for e in check.condition.envs] == [1, 1]  # one-maze sequences
    mazes = [int(r.source_maze.iloc[0]) for r in check.condition.mazes]
    assert min(mazes) >= 4  # the test split: mazes 4 and 5 of 6
    task = TaskParams(start="random", time_limit=5)
    m = run_agent("tiny8", ds, "tdc", 4, task, TINY, demos, encoder, tmp_path / "model.zip", tmp_path / "rep",
                  pairs=PAIRS)  # fmt: skip
    assert m["task"]["training_mazes"] == 3
    rows = [line.split("\t") for line in (tmp_path / "rep/curves.tsv").read_text().splitlines()]
    for column in ("heldout_solved", "heldout_solved_sampled"):
        shares = [float(r[rows[0].index(column)]) for r in rows[1:]]
        assert len(shares) == 2 and all(s in (0.0, 0.5, 1.0) for s in shares)  # every rollout (heldout_every 1)


@given(st.lists(st.integers(0, 3), min_size=1, max_size=60))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_the_maze_action_set_is_the_worlds_four_maze_actions(tiny8, policy_actions):
    ds, demos, encoder = tiny8
    full = make_env(ds, "tdc", 4, TaskParams(time_limit=10), 1, demos, encoder).env
    four = make_env(ds, "tdc", 4, TaskParams(time_limit=10, actions="maze"), 1, demos, encoder).env
    assert four.single_action_space.n == 4 and full.single_action_space.n == 7
    a, b = full.reset(seed=0)[0], four.reset(seed=0)[0]
    for p in policy_actions:  # the same steps as the world's left, right, forward, toggle
        a, ra, ta, ua, _ = full.step(np.array([ACTION_SETS["maze"][p]]))
        b, rb, tb, ub, _ = four.step(np.array([p]))
        assert all(np.array_equal(a[k], b[k]) for k in a) and (ra, ta, ua) == (rb, tb, ub)
    with pytest.raises(ValueError, match="task.actions 'maze' has actions 0..3"):
        four.step(np.array([4]))


def test_the_experts_actions_through_the_maze_action_set_open_its_doors_and_solve_its_mazes(tiny8):
    ds, demos, encoder = tiny8
    four = make_env(ds, "tdc", 4, TaskParams(time_limit=10, actions="maze"), 1, demos, encoder).env
    expert = four.seq.expert_actions
    assert (expert == TOGGLE).any()  # the demos open doors
    policy = {w: p for p, w in enumerate(ACTION_SETS["maze"])}
    four.reset(seed=0)
    for w in expert:
        four.step(np.array([policy[int(w)]]))
    assert four.last_paid[0] == four.seq.num_checkpoints - 1  # every checkpoint, in order: each door opened


def test_an_agent_of_the_maze_action_set_trains_saves_and_plays_world_actions(tiny8, tmp_path):
    from stages.agent.model_file import load_model, read_run_record, trained_task
    from stages.agent.rollout import play, ppo_policy, sequences_condition
    from stages.records import read_frames
    from stages.task.rewards import reward_encoder

    ds, demos, encoder = tiny8
    task = TaskParams(actions="maze", time_limit=10)
    run_agent("tiny8", ds, "tdc", 4, task, TINY, demos, encoder, tmp_path / "model.zip", tmp_path / "rep",
              pairs=PAIRS)  # fmt: skip
    assert read_run_record(tmp_path / "model.zip")["actions"] == "maze"
    model = load_model(tmp_path / "model.zip")
    assert model.action_space.n == 4
    played = trained_task(TaskParams(time_limit=10), model.maze_run)  # the evaluate stage's params: all seven
    assert played.actions == "maze"
    frames, mazes = read_frames(demos / "frames.parquet"), read_mazes(demos / "mazes.parquet")
    cond = sequences_condition("train", frames, mazes, [np.arange(3)], ds, 4, played,
                               reward_encoder(ds, "tdc", encoder), [-1, 0])  # fmt: skip
    (deterministic, sampled) = play(cond, ppo_policy(model, cond))
    for episode in (deterministic, sampled):  # the rollouts record the world's actions
        taken = episode.frames["action"][episode.frames["action"] >= 0]
        assert set(taken.tolist()) <= set(ACTION_SETS["maze"])
