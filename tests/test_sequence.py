"""The maze-sequence task: checkpoints, rewards, time limit, hand-over, cache, bad input."""

import numpy as np
import pytest
from gymnasium.utils import seeding

from stages.expert import MazeSolver
from stages.params import TaskParams
from stages.records import read_frames, read_mazes
from stages.task import MazeSequence, MazeSequenceEnv
from stages.task.cache import EMPTY, _lookup, state_keys
from stages.task.env import TABLE_BATCH
from stages.task.rule import START_KEY
from stages.task.sequence import start_room_states
from stages.world.maze import generate_layout


@pytest.fixture(scope="module")
def demo_dirs(demos_dirs):
    """grid size → the shared tiny demos folder."""
    return {size: path for size, (_, path) in demos_dirs.items()}


class Projection:
    """A fixed random linear map of the frame, L2-normalised: any frames → vectors callable will do."""

    def __init__(self, size, dim=16, seed=0):
        self.w = np.random.default_rng(seed).standard_normal((size * size * 3, dim)).astype(np.float32)
        self.calls = self.frames = 0

    def __call__(self, frames):
        self.calls += 1
        self.frames += len(frames)
        z = frames.reshape(len(frames), -1).astype(np.float32) @ self.w
        return z / np.linalg.norm(z, axis=1, keepdims=True)


def make(demo_dirs, size, every=4, n=1, reward="embedding", goal_checkpoints=False, **kw):
    seq = MazeSequence.from_demos(demo_dirs[size], size, every, goal_checkpoints=goal_checkpoints)
    enc = Projection(size) if reward == "embedding" else None
    return seq, MazeSequenceEnv(seq, n, reward, enc, TaskParams(**kw))


def play(env, actions):
    out = []
    for a in actions:
        out.append(env.step(np.array([a] * env.num_envs)))
    return out


@pytest.mark.parametrize("size, every, goals", [(8, 1, False), (8, 4, False), (16, 4, False), (16, 8, False),
                                                (8, 4, True), (16, 8, True)])  # fmt: skip
def test_expert_collects_every_checkpoint(demo_dirs, size, every, goals):
    seq, env = make(demo_dirs, size, every, tau=1e-6, goal_reward=0.5, goal_checkpoints=goals)
    frames = read_frames(demo_dirs[size] / "frames.parquet")
    last = np.append(np.flatnonzero(np.diff(frames.maze_id)), len(frames) - 1)  # each maze's last frame
    paper = np.arange(every, len(frames), every)
    want = np.union1d(paper, last) if goals else paper  # with goals: every maze's goal frame too, each once
    np.testing.assert_array_equal(seq.checkpoint_frame, want)
    obs, _ = env.reset()
    assert env.observation_space.contains(obs)
    mazes = read_mazes(demo_dirs[size] / "mazes.parquet")
    rewards, steps = [], play(env, seq.expert_actions)
    for t, (obs, r, term, trunc, info) in enumerate(steps):
        assert not trunc[0] and term[0] == (t == len(steps) - 1)
        rewards.append(r[0])
        if t < len(steps) - 1:
            # The policy is shown the next checkpoint's embedding.
            np.testing.assert_array_equal(obs["goal"][0], env.checkpoint_emb[info["checkpoint"][0] + 1])
    assert sum(rewards) == pytest.approx(seq.num_checkpoints + 0.5 * len(mazes))
    assert info["mazes_solved"][0] == len(mazes) and info["max_checkpoint"][0] == seq.num_checkpoints - 1
    assert info["mean_steps_per_maze"][0] == pytest.approx(mazes.expert_length.mean())


def test_checkpoint_index_follows_the_video(demo_dirs):
    """With checkpoint_every = 1 every frame is a checkpoint: after video frame f, checkpoint f − 1 is the last paid."""
    seq, env = make(demo_dirs, 8, every=1)
    env.reset()
    frames = read_frames(demo_dirs[8] / "frames.parquet")
    frame = 0
    for _, r, *_, info in play(env, seq.expert_actions[:60]):
        goal_step = frames.action[frame + 1] < 0  # the next frame is a maze's goal
        frame += 2 if goal_step else 1  # goal frame, then the next maze's first frame
        assert r[0] == (2 if goal_step else 1)
        assert info["checkpoint"][0] == frame - 1
        assert info["maze"][0] == frames.maze_id[frame]


def test_no_double_pay_and_pointer_order(demo_dirs):
    seq, env = make(demo_dirs, 16, every=4)
    env.reset()
    out = play(env, seq.expert_actions[:4])
    assert [o[1][0] for o in out] == [0, 0, 0, 1]
    # Turning away and back returns to checkpoint 0's state again and again: it never pays twice.
    out = play(env, [0, 1] * 10)
    assert all(o[1][0] == 0 for o in out) and out[-1][4]["checkpoint"][0] == 0
    # A checkpoint behind the pointer pays nothing: move the pointer ahead by hand.
    env.reset()
    env.pointer[0] = 2
    rewards = [o[1][0] for o in play(env, seq.expert_actions[:12])]
    assert rewards == [0] * 11 + [1]  # frames 4 and 8 were checkpoints 0 and 1, behind it


def test_time_limit_resets_the_episode(demo_dirs):
    seq, env = make(demo_dirs, 8, reward="sparse", time_limit=10)
    env.reset()
    out = play(env, [0] * 11)
    assert [bool(o[3][0]) for o in out[:10]] == [False] * 9 + [True]
    assert "mazes_solved" in out[9][4] and out[9][4]["mazes_solved"][0] == 0
    # NEXT_STEP autoreset: the step after the end restarts the sequence and pays nothing.
    obs, r, term, trunc, info = out[10]
    assert r[0] == 0 and not trunc[0] and info["maze_steps"][0] == 0
    np.testing.assert_array_equal(obs["grid"][0], seq.start_obs[0])
    # Embedding: the clock restarts at each checkpoint paid.
    seq, env = make(demo_dirs, 16, every=4, time_limit=6)
    env.reset()
    play(env, seq.expert_actions[:4])  # checkpoint 0 on the 4th step
    out = play(env, [0, 1] * 3)
    assert [bool(o[3][0]) for o in out] == [False] * 5 + [True]


def test_maze_hand_over_and_sparse_reward(demo_dirs):
    seq, env = make(demo_dirs, 8, reward="sparse")
    obs, _ = env.reset()
    assert set(obs) == {"grid"}
    mazes = read_mazes(demo_dirs[8] / "mazes.parquet")
    n0 = int(mazes.expert_length[0])
    out = play(env, seq.expert_actions[:n0])
    assert [o[1][0] for o in out] == [0] * (n0 - 1) + [1]
    obs, _, term, _, info = out[-1]
    assert not term[0] and info["maze"][0] == 1 and info["maze_steps"][0] == 0
    np.testing.assert_array_equal(obs["grid"][0], seq.start_obs[1])
    rest = play(env, seq.expert_actions[n0:])
    assert sum(o[1][0] for o in rest) == len(mazes) - 1 and rest[-1][2][0]


@pytest.mark.parametrize("size", [8, 16])
def test_leaving_a_maze_skips_its_missed_checkpoints(demo_dirs, size):
    """A detour through maze 0 misses its checkpoints; after the hand-over maze 1's all pay."""
    seq, env = make(demo_dirs, size, every=1)  # every frame a checkpoint
    mazes = read_mazes(demo_dirs[size] / "mazes.parquet")
    row, first = mazes.iloc[0], mazes.first_frame.to_numpy()
    layout = generate_layout(seeding.np_random(int(row.seed))[0], size, int(row.min_rooms), int(row.max_rooms))
    solver = MazeSolver(layout)
    # Detour: a first action other than the demo's, then an optimal plan from where it leads.
    for first_action in {0, 1, 2} - {int(seq.expert_actions[0])}:
        env.reset()
        paid = env.step(np.array([first_action]))[1][0]
        b = env.batch
        plan = solver.plan(np.random.default_rng(0), b.pos[0], b.direction[0], int(b.open_doors[0]))
        paid += sum(o[1][0] for o in play(env, plan))
        if paid < first[1] - first[0]:  # maze 0's frames after the first, and maze 1's first
            break
    else:
        pytest.skip("every detour rejoined the demo's path")
    assert env.maze[0] == 1 and env.pointer[0] == seq.first_checkpoint[1] + 1
    n1 = int(mazes.expert_length[1])
    start = first[1] - 1  # maze 1's actions in the video
    paid1 = sum(o[1][0] for o in play(env, seq.expert_actions[start : start + n1]))
    assert paid1 == first[2] - first[1]  # every frame of maze 1 after its first, and maze 2's first


def test_encoder_runs_once_per_state(demo_dirs):
    seq, env = make(demo_dirs, 16, every=4, n=8)
    enc = env.cache.encoder
    after_checkpoints = enc.frames
    assert after_checkpoints == seq.num_checkpoints
    calls = enc.calls
    env.reset()
    # The reset tabulates maze 0's start room: each of its states not a checkpoint's, in few calls.
    room, _ = start_room_states(seq, 0)
    new = len(set(room.tolist()) - set(seq.checkpoint_key.tolist()))
    assert enc.frames - after_checkpoints == new
    assert enc.calls - calls == -(-new // TABLE_BATCH)
    rng = np.random.default_rng(0)
    seen, entered = set(), {0}
    for t in range(3000):
        env.step(rng.choice([0, 1, 2, 2, 5], size=8))
        b = env.batch
        entered.update(env.maze.tolist())
        seen.update(state_keys(env.maze, b.open_doors.copy(), b.pos, b.direction, 16).tolist())
        if t == 1499:
            half = enc.frames
    # Only states seen, their turned twins (a new state is encoded with the other three
    # directions of its cell) and the start rooms of mazes entered are ever encoded, each once;
    # the second half of the run (same mazes, mostly known states) costs far less than the first.
    twins = {key - key % 4 + d for key in seen for d in range(4)}
    rooms = {key for m in entered for key in start_room_states(seq, m)[0].tolist()}
    cached = set(env.cache.keys[env.cache.keys != EMPTY].tolist())
    assert cached <= twins | rooms | set(seq.checkpoint_key.tolist()) | set(env._start[:, START_KEY].tolist())
    assert enc.frames - after_checkpoints == len(cached) - len(set(seq.checkpoint_key.tolist()))
    assert enc.frames - half < half - after_checkpoints
    assert enc.calls < 3000


def test_entering_a_maze_tabulates_its_start_room(demo_dirs):
    """Each maze's start room is encoded when an agent first enters it (and on restarts, not again)."""
    seq, env = make(demo_dirs, 8, every=4, time_limit=10)
    env.reset()
    first_maze = seq.expert_actions[: read_mazes(demo_dirs[8] / "mazes.parquet").expert_length[0]]
    play(env, first_maze)  # the expert reaches maze 0's goal: maze 1 is loaded
    assert env.maze[0] == 1 and env._tabulated.tolist()[:3] == [True, True, False]
    assert not env.cache.missing(start_room_states(seq, 1)[0]).any()
    frames = env.cache.encoder.frames
    play(env, [0] * 11)  # the time limit ends the episode; the restart re-enters maze 0
    assert env.maze[0] == 0 and env.cache.encoder.frames == frames


def test_start_room_frames_are_what_the_env_shows(demo_dirs):
    """A tabulated state's frame is the observation there: its embedding is the encoder's of that observation."""
    seq, env = make(demo_dirs, 16, every=4, n=4)
    obs, _ = env.reset()
    rng = np.random.default_rng(1)
    room = set(start_room_states(seq, 0)[0].tolist())
    checked = 0
    for _ in range(300):
        obs, *_ = env.step(rng.choice([0, 1, 2, 2], size=4))
        b = env.batch
        keys = state_keys(env.maze.copy(), b.open_doors.copy(), b.pos.copy(), b.direction.copy(), 16)
        rows = np.empty(4, dtype=np.int64)
        _lookup(env.cache.keys, env.cache.rows, keys, rows)
        for i in np.flatnonzero(np.isin(keys, list(room)) & ~np.isin(keys, seq.checkpoint_key)):
            np.testing.assert_allclose(
                env.cache.store[rows[i]], env.cache.encoder(obs["grid"][i : i + 1])[0], atol=1e-5
            )
            checked += 1
    assert checked > 50


def test_vector_envs_are_independent(demo_dirs):
    seq, one = make(demo_dirs, 8)
    _, two = make(demo_dirs, 8, n=2)
    one.reset()
    two.reset()
    rng = np.random.default_rng(1)
    for a in seq.expert_actions[:80]:
        other = rng.integers(0, 7)
        o1, r1, *_ = one.step(np.array([a]))
        o2, r2, *_ = two.step(np.array([a, other]))
        np.testing.assert_array_equal(o1["grid"][0], o2["grid"][0])
        assert r1[0] == r2[0]


def test_bad_input_names_the_value(demo_dirs, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope: no demos dataset"):
        MazeSequence.from_demos(tmp_path / "nope", 8, 4)
    with pytest.raises(ValueError, match="demos are 8x8 mazes, but grid_size = 16"):
        MazeSequence.from_demos(demo_dirs[8], 16, 4)
    with pytest.raises(ValueError, match="checkpoint_every = 0: must be >= 1"):
        MazeSequence.from_demos(demo_dirs[8], 8, 0)
    seq = MazeSequence.from_demos(demo_dirs[8], 8, 4)
    enc = Projection(8)
    with pytest.raises(ValueError, match=r"tau\n.*greater than or equal to 0"):
        MazeSequenceEnv(seq, 1, "embedding", enc, TaskParams(tau=-0.1))
    with pytest.raises(ValueError, match="reward = 'dense'"):
        MazeSequenceEnv(seq, 1, "dense", enc)
    with pytest.raises(ValueError, match="needs an encoder"):
        MazeSequenceEnv(seq, 1, "embedding")
    with pytest.raises(ValueError, match="task.shaping, task.shaping_per_step, task.observe_state and task.goal_frame"):
        MazeSequenceEnv(seq, 1, "sparse", task=TaskParams(shaping=1.0))
    with pytest.raises(ValueError, match=r"encoder returned shape \(1,\)"):
        MazeSequenceEnv(seq, 1, "embedding", lambda f: np.zeros(len(f), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        MazeSequenceEnv(seq, 1, "embedding", lambda f: np.full((len(f), 4), np.nan, np.float32))
    env = MazeSequenceEnv(seq, 2, "embedding", enc)
    env.reset()
    before = env.batch.state.copy(), env.episode.copy()
    with pytest.raises(ValueError, match="Unknown action: 9"):
        env.step(np.array([2, 9]))
    assert np.array_equal(env.batch.state, before[0]) and np.array_equal(env.episode, before[1])  # none moved


def test_task_params_reject_bad_values():
    from stages.params import ParamsError, parse_params

    good = {"datasets": {"d": {"grid_size": 8, "mazes": 1, "min_rooms": 1, "max_rooms": 2, "seed": 0}}}
    assert parse_params({**good, "task": {"tau": 1e-6}}).task.time_limit == 100
    with pytest.raises(ParamsError, match=r"task\.tau = -1\.0: must be greater than or equal to 0"):
        parse_params({**good, "task": {"tau": -1.0}})
    with pytest.raises(ParamsError, match=r"task\.time_limit = 0"):
        parse_params({**good, "task": {"time_limit": 0}})
