"""The maze world: layout generator, minigrid reference environment, gymnasium ids."""

import gymnasium

from stages.world.maze import MazeLayout, generate_layout, max_rooms

#: gymnasium id → default constructor kwargs (the paper's two grid sizes).
ENV_IDS = {
    "MiniGrid-RoomsMaze-8x8-v0": {"size": 8, "min_rooms": 1, "max_rooms": 2},
    "MiniGrid-RoomsMaze-16x16-v0": {"size": 16, "min_rooms": 3, "max_rooms": 6},
}


def env_id(grid_size: int) -> str:
    """The gymnasium id of the maze world of this grid size."""
    name = f"MiniGrid-RoomsMaze-{grid_size}x{grid_size}-v0"
    if name not in ENV_IDS:
        raise ValueError(f"no maze environment for grid size {grid_size}; known: {sorted(ENV_IDS)}")
    return name


def register_envs() -> None:
    for name, kwargs in ENV_IDS.items():
        if name not in gymnasium.registry:
            gymnasium.register(
                id=name,
                entry_point="stages.world.minigrid_env:RoomsMazeEnv",
                # make_vec(..., vectorization_mode="vector_entry_point"): the numba batch, same dynamics.
                vector_entry_point="stages.world.batched:BatchedRoomsMazeEnv",
                kwargs=kwargs,
            )


__all__ = ["ENV_IDS", "MazeLayout", "env_id", "generate_layout", "max_rooms", "register_envs"]
