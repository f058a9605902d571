"""The task the agent plays: the demos' mazes in video order, paid at checkpoints.

sequence.py   the data: a demos dataset as the task plays it (mazes, checkpoints)
rule.py       the reward rule and the step, numba kernels over every env at once
env.py        the gymnasium VectorEnv around them (observations, encoder calls, shaping)
reference.py  the same task for one env, written plainly: the specification the kernels are held to
cache.py      each state's embedding, computed once
rewards.py    the paper's three rewards (sparse, vae, tdc) as tasks
"""

from stages.task.env import MazeSequenceEnv
from stages.task.sequence import MazeSequence

__all__ = ["MazeSequence", "MazeSequenceEnv"]
