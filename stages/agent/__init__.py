"""The imitation agent (PPO, stable-baselines3) and what it needs from the task."""
