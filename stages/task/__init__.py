"""The task the agent plays: the demos' mazes in video order, paid at checkpoints."""

from stages.task.sequence import MazeSequence, MazeSequenceEnv

__all__ = ["MazeSequence", "MazeSequenceEnv"]
