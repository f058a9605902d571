"""The numba batched maze env against the minigrid reference, step by step."""

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.expert import MazeSolver
from stages.expert.bfs import UNREACHABLE
from stages.world import ENV_IDS
from stages.world.batched import BatchedRoomsMazeEnv

NAMES = sorted(ENV_IDS)


def make_pair(name, n, autoreset_mode=AutoresetMode.NEXT_STEP, **kwargs):
    """(minigrid under SyncVectorEnv, batched env), built from the same id and kwargs."""
    # SyncVectorEnv takes the autoreset mode as a vectorizer argument, the batched env as a kwarg.
    ref = gymnasium.make_vec(
        name, num_envs=n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": autoreset_mode}, **kwargs
    )
    fast = gymnasium.make_vec(
        name, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=autoreset_mode, **kwargs
    )
    return ref, fast


def expert_action(fast, i, solvers):
    """The BFS expert's first optimal action from env i's current state (makes goals frequent)."""
    layout = fast.layouts[i]
    solver = solvers.setdefault(id(layout), MazeSolver(layout))
    b = fast.batch
    s = solver.state(b.pos[i], b.direction[i], int(b.open_doors[i]))
    if solver.h[s] in (0, UNREACHABLE):
        return 2
    return solver.plan(np.random.default_rng(0), b.pos[i], b.direction[i], int(b.open_doors[i]))[0]


def open_doors_in_minigrid(ref, fast) -> np.ndarray:
    """int64[N]: the doors open in each minigrid env, as bits in the batch's door order."""
    b, out = fast.batch, []
    for i, env in enumerate(ref.envs):
        grid = env.unwrapped.grid
        out.append(sum(1 << k for k in range(b.num_doors[i]) if grid.get(*b.door_pos[i, k].tolist()).is_open))
    return np.array(out)


def assert_same(ref_out, fast_out, where):
    for k, what in enumerate(("obs", "reward", "terminated", "truncated")):
        a, b = ref_out[k], fast_out[k]
        assert a.dtype == b.dtype and np.array_equal(a, b), f"{what} differs at {where}"


@settings(max_examples=24, deadline=None)
@given(
    name=st.sampled_from(NAMES),
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 3),
    max_steps=st.integers(3, 60),
    mode=st.sampled_from([AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP]),
    guide=st.floats(0.0, 0.9),
    data=st.data(),
)
def test_parity_with_minigrid(name, seed, n, max_steps, mode, guide, data):
    """Same seeds, same actions → identical obs, rewards, terminations, truncations, infos, open doors."""
    ref, fast = make_pair(name, n, max_steps=max_steps, autoreset_mode=mode)
    o_ref, _ = ref.reset(seed=seed)
    o_fast, _ = fast.reset(seed=seed)
    assert np.array_equal(o_ref, o_fast)
    steps = data.draw(st.integers(20, 120), label="steps")
    # Every minigrid action, toggles (opening and closing doors) and forward often.
    random_actions = data.draw(
        st.lists(
            st.lists(st.sampled_from([0, 1, 2, 2, 2, 3, 4, 5, 5, 6]), min_size=n, max_size=n),
            min_size=steps,
            max_size=steps,
        ),
        label="actions",
    )
    coin = np.random.default_rng(seed)
    solvers: dict = {}
    for t, row in enumerate(random_actions):
        actions = np.array(
            [expert_action(fast, i, solvers) if coin.random() < guide else row[i] for i in range(n)], dtype=np.int64
        )
        r, f = ref.step(actions), fast.step(actions)
        assert_same(r, f, f"step {t}, actions {actions.tolist()}")
        assert np.array_equal(fast.batch.open_doors, open_doors_in_minigrid(ref, fast)), f"open doors at step {t}"
        assert sorted(r[4]) == sorted(f[4])
        if "final_obs" in r[4]:
            assert np.array_equal(r[4]["_final_obs"], f[4]["_final_obs"])
            for i in np.flatnonzero(r[4]["_final_obs"]):
                assert np.array_equal(r[4]["final_obs"][i], f[4]["final_obs"][i])


@pytest.mark.parametrize("name", NAMES)
def test_expert_reaches_goal_with_minigrid_reward(name):
    """Terminations and rewards on goals, then NEXT_STEP autoreset, over many mazes."""
    ref, fast = make_pair(name, 4)
    ref.reset(seed=11)
    fast.reset(seed=11)
    solvers: dict = {}
    goals = 0
    for t in range(400):
        actions = np.array([expert_action(fast, i, solvers) for i in range(4)])
        r, f = ref.step(actions), fast.step(actions)
        assert_same(r, f, f"step {t}")
        goals += int(f[2].sum())
        assert (f[1][f[2]] > 0.1).all() and (f[1][~f[2]] == 0).all()
    assert goals >= 8


def test_seed_semantics_match_sync_vector_env():
    name = NAMES[0]
    ref, fast = make_pair(name, 3)
    # An int seeds env i with seed + i: each env is the single env reset with that seed.
    obs, _ = fast.reset(seed=40)
    assert np.array_equal(obs, ref.reset(seed=40)[0])
    for i in range(3):
        single, _ = gymnasium.make(name).reset(seed=40 + i)
        assert np.array_equal(obs[i], single)
    # A list seeds each env; None (or no seed at all) keeps that env's generator
    # running, so the next maze is the generator's next draw, as in minigrid.
    for seed in ([7, None, 9], None, None, [1, 2, 3], None):
        assert np.array_equal(ref.reset(seed=seed)[0], fast.reset(seed=seed)[0]), seed
    with pytest.raises(ValueError, match="length must match num_envs=3"):
        fast.reset(seed=[1, 2])


def test_reset_mask_resets_only_those_envs():
    ref, fast = make_pair(NAMES[1], 3)
    ref.reset(seed=3)
    fast.reset(seed=3)
    for _ in range(5):
        a = np.array([2, 1, 0])
        assert_same(ref.step(a), fast.step(a), "before mask")
    mask = np.array([False, True, False])
    r, _ = ref.reset(seed=[None, 99, None], options={"reset_mask": mask.copy()})
    f, _ = fast.reset(seed=[None, 99, None], options={"reset_mask": mask.copy()})
    assert np.array_equal(r, f)
    with pytest.raises(ValueError, match="reset_mask"):
        fast.reset(options={"reset_mask": np.zeros(3, dtype=bool)})


def test_make_vec_defaults_to_batched_and_spaces_match():
    name = NAMES[1]
    env = gymnasium.make_vec(name, num_envs=5)
    ref = gymnasium.make_vec(name, num_envs=5, vectorization_mode="sync")
    assert isinstance(env.unwrapped, BatchedRoomsMazeEnv)
    assert env.observation_space == ref.observation_space
    assert env.action_space == ref.action_space
    assert env.single_observation_space == ref.single_observation_space
    assert env.metadata["autoreset_mode"] == ref.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_bad_actions_and_arguments():
    env = BatchedRoomsMazeEnv(num_envs=2, size=8)
    env.reset(seed=0)
    before = env.batch.state.copy(), env.batch.grids.copy()
    with pytest.raises(ValueError, match="Unknown action: 7"):
        env.step(np.array([2, 7]))
    assert np.array_equal(env.batch.state, before[0]) and np.array_equal(env.batch.grids, before[1])  # none moved
    with pytest.raises(ValueError, match="actions must be 2 integers"):
        env.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        BatchedRoomsMazeEnv(num_envs=0)
    with pytest.raises(ValueError, match="impossible for a 8x8 grid"):
        BatchedRoomsMazeEnv(num_envs=1, size=8, min_rooms=1, max_rooms=5)
    disabled = BatchedRoomsMazeEnv(num_envs=1, size=8, max_steps=1, autoreset_mode="Disabled")
    disabled.reset(seed=0)
    disabled.step(np.array([0]))
    with pytest.raises(RuntimeError, match="reset them first"):
        disabled.step(np.array([0]))


@pytest.mark.parametrize("name", NAMES)
def test_load_layout_draws_what_encode_draws(name):
    """The kernel's in-place drawing of a maze is `MazeLayout.encode()`, agent-free cells included."""
    from stages.world.maze import OBJ_EMPTY, generate_layout

    kw = ENV_IDS[name]
    env = BatchedRoomsMazeEnv(num_envs=2, **kw)
    rng = np.random.default_rng(5)
    for _ in range(50):
        layout = generate_layout(rng, kw["size"], kw["min_rooms"], kw["max_rooms"])
        env.batch.load_layout(1, layout)
        want = layout.encode()
        np.testing.assert_array_equal(env.batch.obs[1], want)
        want[layout.start_pos] = (OBJ_EMPTY, 0, 0)
        np.testing.assert_array_equal(env.batch.cells[1], want)
        assert tuple(env.batch.pos[1]) == layout.start_pos and env.batch.direction[1] == layout.start_dir
        assert env.batch.num_doors[1] == len(layout.doors)
        np.testing.assert_array_equal(env.batch.door_pos[1, : len(layout.doors)], layout.doors)


def test_returned_arrays_are_fresh_unless_copy_false():
    """As SyncVectorEnv: a later step never overwrites what an earlier one returned (copy=False: obs may)."""
    env = BatchedRoomsMazeEnv(num_envs=2, size=8)
    obs0, _ = env.reset(seed=1)
    first = env.step(np.array([2, 1]))
    kept = [x.copy() for x in first[:4]]
    for _ in range(5):
        env.step(np.array([1, 1]))
    for a, b in zip(first[:4], kept):
        np.testing.assert_array_equal(a, b)
    shared = BatchedRoomsMazeEnv(num_envs=2, size=8, copy=False)
    obs, _ = shared.reset(seed=1)
    assert shared.step(np.array([1, 1]))[0] is obs is shared.batch.obs
