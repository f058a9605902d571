"""The task's numba kernels against their specification (stages/task/reference.py), step for step:
rewards, ends, observations, goal and state embeddings and infos over random mazes, actions, τ (given
or a fraction of the step scale, on raw or unit embeddings), windows, starts, shaping (given or per
step scale), time limits, checkpoint spacings, the previous action observed or not, and both rewards."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stages.expert import MazeSolver
from stages.params import TaskParams
from stages.records import read_mazes
from stages.task import MazeSequence, MazeSequenceEnv
from stages.task.reference import ReferenceTask


def exact(frames):
    """The frame's codes as a float vector: distances are exact whatever the batch (so no float
    rounding decides a pay test), and states a few cells apart lie a few units apart."""
    return frames.reshape(len(frames), -1).astype(np.float32)


@pytest.fixture(scope="module")
def worlds(demos_dirs):
    return {size: (demos, read_mazes(demos / "mazes.parquet")) for size, (_, demos) in demos_dirs.items()}


def expert_action(ref: ReferenceTask, rng) -> int:
    """The BFS expert's first action from the reference's current state (makes goals and checkpoints frequent)."""
    base = ref.env.unwrapped
    layout = base.layout
    mask = sum(1 << k for k, (x, y) in enumerate(layout.doors.tolist()) if base.grid.get(x, y).is_open)
    return MazeSolver(layout).plan(rng, tuple(base.agent_pos), base.agent_dir, mask)[0]


def same(kernel, ref, where):
    k_obs, k_reward, k_term, k_trunc, k_info = kernel
    r_obs, r_reward, r_term, r_trunc, r_info = ref
    assert set(k_obs) == set(r_obs), where
    for key in r_obs:
        np.testing.assert_array_equal(k_obs[key][0], r_obs[key], err_msg=f"{where}: {key}")
    assert (float(k_reward[0]), bool(k_term[0]), bool(k_trunc[0])) == (r_reward, r_term, r_trunc), where
    for key, value in r_info.items():
        assert k_info[f"_{key}"][0], f"{where}: info {key} missing"
        np.testing.assert_equal(k_info[key][0], value, err_msg=f"{where}: info {key}")
    extra = {k for k in k_info if not k.startswith("_") and k_info[f"_{k}"][0]} - set(r_info)
    assert not extra, f"{where}: kernel infos {extra} the reference has not"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    size=st.sampled_from([8, 16]),
    reward=st.sampled_from(["embedding", "sparse"]),
    every=st.sampled_from([1, 3, 4]),
    tau=st.sampled_from([1e-6, 3.5, 9.5, 12.5, 14.5, 30.0]),
    tau_fraction=st.sampled_from([None, None, 0.3, 1.0]),
    norm=st.sampled_from(["none", "unit"]),
    window=st.sampled_from([1, 1, 2, 5]),
    start=st.sampled_from(["first", "random", "frontier"]),
    shaping=st.sampled_from([0.0, 0.0, 0.5, "per_step"]),
    observe_state=st.booleans(),
    observe_action=st.booleans(),
    goal_frame=st.booleans(),
    goal_checkpoints=st.booleans(),
    time_limit=st.sampled_from([2, 6, 40]),
    goal_reward=st.sampled_from([0.0, 0.5]),
    guide=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_the_kernel_follows_the_reference(
    worlds, size, reward, every, tau, tau_fraction, norm, window, start, shaping, observe_state, observe_action,
    goal_frame, goal_checkpoints, time_limit, goal_reward, guide, seed,
):  # fmt: skip
    demos, mazes = worlds[size]
    seq = MazeSequence.from_demos(demos, size, every, goal_checkpoints=goal_checkpoints)
    embedding = reward == "embedding"
    per_step = embedding and shaping == "per_step"
    task = TaskParams(
        tau=tau, tau_fraction=tau_fraction, embedding_norm=norm, window=window, start=start, time_limit=time_limit,
        goal_reward=goal_reward, shaping=shaping if embedding and not per_step else 0.0,
        shaping_per_step=0.2 if per_step else None, observe_state=observe_state and embedding,
        goal_frame=goal_frame and embedding, observe_action=observe_action,
    )  # fmt: skip
    encoder = exact if embedding else None
    env = MazeSequenceEnv(seq, 1, reward, encoder, task, gamma=0.9)
    ref = ReferenceTask(seq, mazes, reward, exact, task, gamma=0.9, seed=seed)
    assert not embedding or (env.tau, env.shaping) == (ref.tau, ref.shaping)
    (obs, info), (r_obs, r_info) = env.reset(seed=seed), ref.reset()
    same((obs, np.zeros(1), np.zeros(1, bool), np.zeros(1, bool), info), (r_obs, 0.0, False, False, r_info), "reset")
    rng = np.random.default_rng(seed)
    for t in range(250):
        action = expert_action(ref, rng) if rng.random() < guide and not ref.ended else int(rng.integers(7))
        same(env.step(np.array([action])), ref.step(action), f"step {t} (action {action})")
