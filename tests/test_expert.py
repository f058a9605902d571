"""The BFS expert is action-optimal: checked against an independent search that
steps the minigrid reference environment itself."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from minigrid_search import shortest_path_to_goal

from stages.expert import MazeSolver
from stages.expert.bfs import UNREACHABLE
from stages.world.minigrid_env import RoomsMazeEnv


def replay(env: RoomsMazeEnv, actions) -> bool:
    for i, a in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            return terminated and i == len(actions) - 1 and tuple(env.agent_pos) == env.layout.goal_pos
    return False


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    world=st.sampled_from([(8, 1, 2), (8, 2, 3), (10, 2, 3), (12, 3, 4)]),
    tie_seed=st.integers(0, 1000),
)
def test_expert_plan_is_optimal_and_reaches_goal(seed, world, tie_seed):
    size, lo, hi = world
    env = RoomsMazeEnv(size=size, min_rooms=lo, max_rooms=hi)
    env.reset(seed=seed)
    solver = MazeSolver(env.layout)
    plan = solver.plan(np.random.default_rng(tie_seed), env.agent_pos, env.agent_dir)
    assert len(plan) == solver.distance(env.agent_pos, env.agent_dir) == shortest_path_to_goal(env)
    assert replay(env, plan)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), prefix=st.integers(1, 30))
def test_random_prefix_never_touches_goal_and_demo_still_optimal(seed, prefix):
    env = RoomsMazeEnv(size=8, min_rooms=1, max_rooms=2)
    env.reset(seed=seed)
    solver = MazeSolver(env.layout)
    rng = np.random.default_rng(seed)
    actions, (pos, d, mask) = solver.random_prefix(rng, env.agent_pos, env.agent_dir, prefix)
    assert len(actions) == prefix
    for a in actions:
        _, _, terminated, _, _ = env.step(a)
        assert not terminated
    assert (tuple(env.agent_pos), env.agent_dir) == (pos, d)
    opened = sum(1 << k for k, (x, y) in enumerate(env.layout.doors) if env.grid.get(int(x), int(y)).is_open)
    assert opened == mask
    plan = solver.plan(rng, pos, d, mask)
    assert len(plan) == shortest_path_to_goal(env)
    assert replay(env, plan)


def test_ties_are_broken_by_the_generator():
    env = RoomsMazeEnv(size=16, min_rooms=3, max_rooms=6)
    env.reset(seed=0)
    solver = MazeSolver(env.layout)
    plans = {tuple(solver.plan(np.random.default_rng(s), env.agent_pos, env.agent_dir)) for s in range(20)}
    assert len(plans) > 1  # a 16×16 maze has many optimal paths
    assert len({len(p) for p in plans}) == 1
    same = [solver.plan(np.random.default_rng(3), env.agent_pos, env.agent_dir) for _ in range(2)]
    assert same[0] == same[1]


def test_walls_are_unreachable_states():
    env = RoomsMazeEnv(size=8, min_rooms=1, max_rooms=2)
    env.reset(seed=0)
    solver = MazeSolver(env.layout)
    assert solver.distance((0, 0), 0) == UNREACHABLE
    with pytest.raises(RuntimeError, match="unreachable"):
        solver.plan(np.random.default_rng(0), (0, 0), 0)
