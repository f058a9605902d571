"""The maze-sequence task for one env, written plainly: minigrid's own dynamics and the reward rule in
a few lines. `stages/task/sequence.py` computes the same in numba for many envs at once;
tests/test_task_reference.py holds the two to each other step for step.

The rule: after each action, the state the agent stepped into (and, on a maze's goal, the next
maze's start state, which follows the goal in the video) pays +1 if its embedding lies within tau
of the next checkpoint's; the pointer then moves past that checkpoint. Entering maze m moves the
pointer to m's first checkpoint at least. A goal pays `goal_pay`. The episode ends after the last
maze's goal (terminated) or after `time_limit` steps without progress (truncated).
"""

import gymnasium
import numpy as np

import stages  # noqa: F401  (registers the environments)


class ReferenceTask:
    """One env of `MazeSequenceEnv(seq, 1, reward, encoder, tau, time_limit, goal_reward)`."""

    def __init__(self, seq, mazes, reward, encoder, tau, time_limit, goal_reward):
        self.seq, self.mazes, self.embedding = seq, mazes, reward == "embedding"
        self.tau, self.time_limit = tau, time_limit
        self.goal_pay = goal_reward if self.embedding else 1.0
        self.encoder = encoder
        if self.embedding:
            self.checkpoint_emb = encoder(seq.checkpoint_obs)
            # A checkpoint's own state gets the checkpoint's embedding, as in the task's cache.
            self.known = {(int(m), o.tobytes()): e for m, o, e in
                          zip(seq.checkpoint_maze, seq.checkpoint_obs, self.checkpoint_emb)}  # fmt: skip
        self.ended = False
        self.reset()

    def load(self, m):
        row = self.mazes.iloc[m]
        self.env = gymnasium.make(row.env_id, min_rooms=int(row.min_rooms), max_rooms=int(row.max_rooms),
                                  max_steps=10**9)  # fmt: skip
        obs, _ = self.env.reset(seed=int(row.seed))
        self.m, self.maze_steps = m, 0
        return obs

    def reset(self):
        self.obs = self.load(0)
        self.pointer, self.last_paid, self.idle, self.solved, self.solved_steps = 0, -1, 0, 0, 0
        return self.observation(), self.info()

    def phi(self, obs):
        key = (self.m, obs.tobytes())
        if key not in self.known:
            self.known[key] = self.encoder(obs[None])[0]
        return self.known[key]

    def pays(self, obs) -> bool:
        """The rule: within tau of the next checkpoint (and there is one)."""
        if not self.embedding or self.pointer >= self.seq.num_checkpoints:
            return False
        d = self.phi(obs).astype(np.float64) - self.checkpoint_emb[self.pointer]
        return float(d @ d) < self.tau * self.tau

    def step(self, action):
        if self.ended:  # the step after an episode's end restarts it; the action is ignored
            self.ended = False
            obs, info = self.reset()
            return obs, 0.0, False, False, info
        obs, _, goal, _, _ = self.env.step(int(action))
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
            if self.pays(state):
                self.last_paid, self.pointer = self.pointer, self.pointer + 1
                reward += 1.0
                progress = True
            if k == 0 and goal and not terminated:  # the next maze's start follows the goal
                visited.append(self.load(self.m + 1))
                self.pointer = max(self.pointer, int(self.seq.first_checkpoint[self.m]))
        self.obs = visited[-1]
        self.idle = 0 if progress else self.idle + 1
        truncated = not terminated and self.idle >= self.time_limit
        self.ended = terminated or truncated
        return self.observation(), reward, terminated, truncated, self.info(end=self.ended)

    def observation(self):
        out = {"grid": self.obs}
        if self.embedding:
            c = self.seq.num_checkpoints
            out["goal"] = (
                self.checkpoint_emb[self.pointer] if self.pointer < c else np.zeros_like(self.checkpoint_emb[0])
            )
        return out

    def info(self, end=False):
        info = {"maze": self.m, "checkpoint": self.last_paid, "maze_steps": self.maze_steps}
        if end:
            info["mazes_solved"], info["max_checkpoint"] = self.solved, self.last_paid
            info["mean_steps_per_maze"] = self.solved_steps / self.solved if self.solved else np.nan
        return info
