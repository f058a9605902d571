"""Learning from demonstration videos with temporal-distance embeddings.

Importing the package registers the maze environments with gymnasium
(`MiniGrid-RoomsMaze-8x8-v0`, `MiniGrid-RoomsMaze-16x16-v0`).
"""

from stages.world import register_envs

register_envs()
