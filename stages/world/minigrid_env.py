"""`MiniGrid-RoomsMaze-*`: the maze world as a minigrid environment (the reference).

`gymnasium.make("MiniGrid-RoomsMaze-16x16-v0").reset(seed=s)` builds maze `s`
from `generate_layout(env.np_random, ...)`, so one seed gives one maze everywhere.
Observations are minigrid's full-grid encoding, uint8[W, W, 3] =
(object, colour, state), with the agent's cell set to (10, 0, direction): the
layout of `minigrid.wrappers.FullyObsWrapper`, returned directly so that every
stage sees the same array.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from minigrid.core.constants import IDX_TO_COLOR
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door, Goal
from minigrid.minigrid_env import MiniGridEnv

from stages.world.maze import COLOR_RED, OBJ_AGENT, MazeLayout, check_rooms, generate_layout

MISSION = "open the doors and get to the green goal square"


def layout_to_grid(layout: MazeLayout) -> Grid:
    """A minigrid Grid holding the layout's walls, closed doors and goal."""
    grid = Grid(layout.size, layout.size)
    for x, y in zip(*np.nonzero(layout.walls)):
        grid.wall_rect(int(x), int(y), 1, 1)
    for (x, y), color in zip(layout.doors, layout.door_colors):
        grid.set(int(x), int(y), Door(IDX_TO_COLOR[int(color)], is_open=False, is_locked=False))
    grid.set(*layout.goal_pos, Goal())
    return grid


class RoomsMazeEnv(MiniGridEnv):
    """N×N grid, `min_rooms`–`max_rooms` rooms chained by closed, unlocked doors.

    Reward and termination are minigrid's: reaching the goal ends the episode
    with reward 1 − 0.9·steps/max_steps; `max_steps` truncates.
    """

    def __init__(
        self,
        size: int = 8,
        min_rooms: int = 1,
        max_rooms: int = 2,
        max_steps: int | None = None,
        **kwargs,
    ):
        check_rooms(size, min_rooms, max_rooms)
        self.min_rooms, self.max_rooms = min_rooms, max_rooms
        self.layout: MazeLayout | None = None
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: MISSION),
            grid_size=size,
            max_steps=max_steps if max_steps is not None else 4 * size * size,
            see_through_walls=True,
            **kwargs,
        )
        self.observation_space = spaces.Box(0, 255, (size, size, 3), dtype=np.uint8)

    def _gen_grid(self, width: int, height: int) -> None:
        self.layout = generate_layout(self.np_random, width, self.min_rooms, self.max_rooms)
        self.grid = layout_to_grid(self.layout)
        self.agent_pos = self.layout.start_pos
        self.agent_dir = self.layout.start_dir
        self.mission = MISSION
        # Walls, floor and goal never change in this world (pickup and drop find
        # nothing to take or drop), so the grid is encoded once per maze and only
        # the doors are re-encoded per step: `Grid.encode()` over all cells would
        # dominate the step.
        self._static_obs = self.grid.encode()
        self._doors = [(int(x), int(y), self.grid.get(int(x), int(y))) for x, y in self.layout.doors]

    def gen_obs(self) -> np.ndarray:
        """Full-grid encoding, as `FullyObsWrapper` computes it."""
        obs = self._static_obs.copy()
        for x, y, door in self._doors:
            obs[x, y] = door.encode()
        obs[self.agent_pos[0], self.agent_pos[1]] = (OBJ_AGENT, COLOR_RED, self.agent_dir)
        return obs
