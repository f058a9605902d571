"""An independent exhaustive search over minigrid's own `step` (for tests only).

States are restored into the env by hand (agent pose, door states), so the
search shares nothing with the project's BFS but the maze itself.
"""

from stages.world.minigrid_env import RoomsMazeEnv


def shortest_path(env: RoomsMazeEnv, is_target) -> int:
    """Fewest actions (any of minigrid's 7) from the env's current state until
    `is_target(env, terminated)` holds; the env is left in its start state."""
    doors = [env.grid.get(int(x), int(y)) for x, y in env.layout.doors]

    def snapshot():
        return (tuple(int(v) for v in env.agent_pos), int(env.agent_dir), tuple(d.is_open for d in doors))

    def restore(state):
        pos, d, opened = state
        env.agent_pos, env.agent_dir, env.step_count = pos, d, 0
        for door, is_open in zip(doors, opened):
            door.is_open = is_open

    start = snapshot()
    if is_target(env, False):
        return 0
    seen, frontier, depth = {start}, [start], 0
    while frontier:
        depth += 1
        nxt = []
        for state in frontier:
            for action in range(7):
                restore(state)
                _, _, terminated, _, _ = env.step(action)
                if is_target(env, terminated):
                    restore(start)
                    return depth
                new = snapshot()
                if new not in seen and not terminated:
                    seen.add(new)
                    nxt.append(new)
        frontier = nxt
    restore(start)
    raise AssertionError("target unreachable")


def shortest_path_to_goal(env: RoomsMazeEnv) -> int:
    return shortest_path(env, lambda e, terminated: terminated)
