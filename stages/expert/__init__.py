"""The BFS expert: action-optimal demonstrations over the full maze state."""

from stages.expert.bfs import EXPERT_ACTIONS, MazeSolver

__all__ = ["EXPERT_ACTIONS", "MazeSolver"]
