"""The specification of the maze-sequence task: one env, written plainly, on minigrid's own dynamics.

`rule.py` computes the same in numba for many envs at once; tests/test_task_reference.py holds the
two to each other step for step. Read this file to know what the agent is paid for.

The rule: after each action, the state the agent stepped into (and, on a maze's goal, the next
maze's start state, which follows the goal in the video) pays +1 if its embedding lies within τ of
one of the next `window` checkpoints' (1: the next one, the paper's rule); the pointer then moves
past the first such checkpoint. Entering maze m moves the pointer to m's first checkpoint at least.
A goal pays `goal_pay`. The episode ends after the last maze's goal (terminated) or after
`time_limit` steps without progress (truncated); the step after an end begins the next episode, at
maze 0 or at the maze `rule.start_maze` draws: from all the sequence's (`start: random`) or from maze 0
to the furthest this env has entered in any episode (`start: frontier`). With `shaping` > 0 every step
also pays shaping·(γΦ(s′) − Φ(s)), Φ(s) = −‖φ(s) − φ(next checkpoint)‖ (0 with none left or once
terminated; a restart step pays nothing). φ is the encoder's embedding, mean-centred on the
checkpoints' mean and L2-normalised under `embedding_norm: unit`; `tau_fraction` makes τ that
fraction of the median ‖φ(t) − φ(t + 1)‖ over the sequence's consecutive-frame sample, and
`shaping_per_step` makes shaping that number divided by it.
With `observe_action` the observation also holds the step's action one-hot, zeros where the agent stands
at a maze's start (a new episode, or the maze after a goal).
"""

import gymnasium
import numpy as np

import stages  # noqa: F401  (registers the environments)
from stages.params import TaskParams
from stages.task.rule import start_maze


def unit(emb, centre):
    """Rows less `centre`, L2-normalised."""
    x = (emb - centre).astype(np.float32)
    norm = np.sqrt((x * x).sum(axis=1, keepdims=True))
    return x / np.where(norm > 0, norm, 1)


class ReferenceTask:
    """One env of `MazeSequenceEnv(seq, 1, reward, encoder, task, gamma)` after `reset(seed=seed)`;
    `mazes`: the sequence's mazes.parquet rows (how minigrid builds each maze)."""

    def __init__(self, seq, mazes, reward, encoder, task: TaskParams, gamma=0.99, seed=0):
        self.seq, self.mazes, self.embedding, self.task = seq, mazes, reward == "embedding", task
        self.gamma, self.seed, self.episodes = gamma, seed, 0
        self.goal_pay = task.goal_reward if self.embedding else 1.0
        self.tau, self.shaping = task.tau, task.shaping
        if self.embedding:
            raw = encoder(seq.checkpoint_obs)
            self.encoder = encoder
            if task.embedding_norm == "unit":
                centre = raw.mean(axis=0)
                self.encoder = lambda frames: unit(encoder(frames), centre)
            self.checkpoint_emb = self.encoder(seq.checkpoint_obs)
            if task.tau_fraction is not None or task.shaping_per_step is not None:
                pairs = seq.consecutive_obs
                emb = self.encoder(pairs.reshape(-1, *pairs.shape[2:]))
                step = float(np.median(np.linalg.norm(emb[0::2] - emb[1::2], axis=1)))
                if task.tau_fraction is not None:
                    self.tau = task.tau_fraction * step
                if task.shaping_per_step is not None:
                    self.shaping = task.shaping_per_step / step
            # A checkpoint's own state gets the checkpoint's embedding, as in the task's cache.
            self.known = {(int(m), o.tobytes()): e for m, o, e in
                          zip(seq.checkpoint_maze, seq.checkpoint_obs, self.checkpoint_emb)}  # fmt: skip
        self.ended = False  # call reset() first, as with the env
        self.frontier = 0  # the furthest maze entered in any episode (`start: frontier` draws up to it)

    def load(self, m):
        row = self.mazes.iloc[m]
        self.env = gymnasium.make(row.env_id, min_rooms=int(row.min_rooms), max_rooms=int(row.max_rooms),
                                  max_steps=10**9)  # fmt: skip
        obs, _ = self.env.reset(seed=int(row.seed))
        self.m, self.maze_steps = m, 0
        return obs

    def reset(self):
        first = 0
        if self.task.start == "random":
            first = int(start_maze(self.seed, 0, self.episodes, self.seq.num_mazes))
        elif self.task.start == "frontier":
            first = int(start_maze(self.seed, 0, self.episodes, self.frontier + 1))
        self.episodes += 1
        self.obs = self.load(first)
        self.pointer = int(self.seq.first_checkpoint[first])
        self.last_paid, self.idle, self.solved, self.solved_steps, self.paid = -1, 0, 0, 0, 0
        self.potential = self.phi_potential(self.obs)
        return self.observation(), self.info()

    def phi(self, obs):
        key = (self.m, obs.tobytes())
        if key not in self.known:
            self.known[key] = self.encoder(obs[None])[0]
        return self.known[key]

    def phi_potential(self, obs) -> float:
        """Φ(s) = −‖φ(s) − φ(next checkpoint)‖, 0 when none is left (or no shaping)."""
        if not self.embedding or self.shaping == 0 or self.pointer >= self.seq.num_checkpoints:
            return 0.0
        d = self.phi(obs).astype(np.float64) - self.checkpoint_emb[self.pointer]
        return -float(np.sqrt((d * d).sum()))

    def paid_checkpoint(self, obs) -> int:
        """The rule: the first of the next `window` checkpoints within τ of the state, or −1."""
        if not self.embedding:
            return -1
        for p in range(self.pointer, min(self.pointer + self.task.window, self.seq.num_checkpoints)):
            d = (self.phi(obs) - self.checkpoint_emb[p]).astype(np.float32)
            # float32 squares summed in float64, in order: the kernel's arithmetic, so ties at τ go alike
            if float(np.cumsum((d * d).astype(np.float64))[-1]) < self.tau * self.tau:
                return p
        return -1

    def step(self, action):
        if self.ended:  # the step after an episode's end restarts it; the action is ignored
            self.ended = False
            obs, info = self.reset()
            return obs, 0.0, False, False, info
        obs, _, goal, _, _ = self.env.step(int(action))
        self.action = int(action)
        self.maze_steps += 1
        reward, progress, terminated = 0.0, False, False
        visited = [obs]
        if goal:
            reward += self.goal_pay
            progress = True
            self.solved += 1
            self.solved_steps += self.maze_steps
            if self.m + 1 == self.seq.num_mazes:
                terminated = True
        for k, state in enumerate(visited):
            p = self.paid_checkpoint(state)
            if p >= 0:
                self.last_paid, self.pointer = p, p + 1
                self.paid += 1
                reward += 1.0
                progress = True
            if k == 0 and goal and not terminated:  # the next maze's start follows the goal
                visited.append(self.load(self.m + 1))
                self.frontier = max(self.frontier, self.m)
                self.pointer = max(self.pointer, int(self.seq.first_checkpoint[self.m]))
        self.obs = visited[-1]
        potential = 0.0 if terminated else self.phi_potential(self.obs)
        reward += self.shaping * (self.gamma * potential - self.potential)
        self.potential = potential
        self.idle = 0 if progress else self.idle + 1
        truncated = not terminated and self.idle >= self.task.time_limit
        self.ended = terminated or truncated
        return self.observation(), reward, terminated, truncated, self.info(end=self.ended)

    def observation(self):
        out = {"grid": self.obs}
        if self.task.observe_action:
            out["action"] = np.zeros(self.env.action_space.n, np.float32)
            if self.maze_steps > 0:
                out["action"][self.action] = 1.0
        if self.embedding:
            c = self.seq.num_checkpoints
            out["goal"] = (
                self.checkpoint_emb[self.pointer] if self.pointer < c else np.zeros_like(self.checkpoint_emb[0])
            )
            if self.task.observe_state:
                out["state"] = self.phi(self.obs)
            if self.task.goal_frame:
                frames = self.seq.checkpoint_obs
                out["goal_frame"] = frames[self.pointer] if self.pointer < c else np.zeros_like(frames[0])
        return out

    def info(self, end=False):
        info = {"maze": self.m, "checkpoint": self.last_paid, "maze_steps": self.maze_steps}
        if end:
            info["mazes_solved"], info["max_checkpoint"] = self.solved, self.last_paid
            info["checkpoints_paid"] = self.paid
            info["mean_steps_per_maze"] = self.solved_steps / self.solved if self.solved else np.nan
        return info
