"""Benchmark of PPO end to end (`python -m stages.bench ppo`): env steps per second of `model.learn`,
rollouts and updates, everything included, on 16×16 mazes with 16 envs and the same PPO settings
(params.agent), in one process:

    reference  SB3 PPO on minigrid's own env (`gymnasium.make` of our 16×16 id, `DummyVecEnv` of 16,
               minigrid's sparse reward) with the policy network of the paper's PPO code: a per-channel
               embedding to 8, conv 3×3 stride 2 with 64, 128, 256 channels, linear to 512
    ours       the agent stage's run: the sequence task with the `tdc` reward (the dataset's TDC file if
               trained, else the stage's TDC network with random weights), our features extractor

Repeats alternate between the two (the machine is noisy); medians are printed, with the split of
each run's time between rollouts and updates. Setup (reading the demos, embedding the checkpoints)
is timed apart: it happens once per run, not per step.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import gymnasium
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from stages.agent.train import PhaseTimer, make_ppo, ppo_settings, update_threads
from stages.encoders.networks import VOCAB
from stages.params import AgentParams, load_params
from stages.paths import DatasetPaths


class PaperCodeNet(BaseFeaturesExtractor):
    """The policy network of the paper's PPO code: per-channel embeddings to 8, three 3×3 stride-2 convs
    (64, 128, 256), linear to 512. Takes SB3's channel-first grid, float codes."""

    def __init__(self, observation_space: gymnasium.spaces.Box):
        super().__init__(observation_space, 512)
        size = observation_space.shape[1]
        self.embed = nn.ModuleList(nn.Embedding(v, 8) for v in VOCAB)
        layers, c = [], 3 * 8
        for out in (64, 128, 256):
            layers += [nn.Conv2d(c, out, 3, stride=2, padding=1), nn.ReLU()]
            c, size = out, (size + 1) // 2
        self.net = nn.Sequential(*layers, nn.Flatten(), nn.Linear(c * size * size, 512), nn.ReLU())

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        codes = grid.long()
        x = torch.cat([e(codes[:, c]) for c, e in enumerate(self.embed)], dim=-1)  # [B, W, W, 24]
        return self.net(x.permute(0, 3, 1, 2))


def reference_ppo(params: AgentParams, grid_size: int = 16) -> PPO:
    name = f"MiniGrid-RoomsMaze-{grid_size}x{grid_size}-v0"
    env = DummyVecEnv([lambda: gymnasium.make(name) for _ in range(params.n_envs)])
    policy = {"features_extractor_class": PaperCodeNet, "normalize_images": False}
    return PPO("CnnPolicy", env, policy_kwargs=policy, **ppo_settings(params))


def timed_learn(model: PPO, steps: int, threads: int) -> tuple[float, float, float]:
    """(steps/s, rollout seconds, update seconds) of `model.learn(steps)`."""
    timer = PhaseTimer(threads)
    t = time.perf_counter()
    model.learn(steps, callback=timer, log_interval=None)
    return model.num_timesteps / (time.perf_counter() - t), timer.rollout_seconds, timer.update_seconds


def bench_ppo(repeats: int, ours_steps: int = 65_536, reference_steps: int = 8192, params_path="params.yaml") -> None:
    from stages.agent.train import make_env

    params = load_params(params_path)
    name = "maze16_10k"
    paths = DatasetPaths(name)
    agent = params.agent.model_copy(update={"n_envs": 16})
    threads = update_threads(agent)
    if not paths.demos.exists():
        raise SystemExit(f"{paths.demos} missing: run `dvc repro demos@{name}` first")
    encoder_path = paths.encoder("tdc")
    scratch = tempfile.TemporaryDirectory()
    if not encoder_path.exists():  # the stage's TDC network with random weights, saved as the stage saves one
        from stages.encoders import save_encoder
        from stages.encoders.kinds import build_network
        from stages.encoders.networks import NetConfig

        t_ = params.tdc
        cfg = NetConfig("tdc", 16, t_.channels, t_.embedding_dim, t_.downsample, classes=len(params.pairs.buckets))
        torch.manual_seed(0)
        encoder_path = Path(scratch.name) / "random-tdc.safetensors"
        save_encoder(encoder_path, build_network(cfg), cfg, {})
    t = time.perf_counter()
    dataset, task = params.dataset(name), params.task
    env = make_env(dataset, "tdc", params.checkpoint_every, task, 16, paths.demos, encoder_path, agent.truncation)
    setup = time.perf_counter() - t
    rows: dict[str, list[tuple[float, float, float]]] = {"reference": [], "ours": []}
    for _ in range(repeats):
        # A fresh model each repeat; the env (and its embedding cache) carries over, as in one long run.
        ref = reference_ppo(agent)
        ref.learn(agent.n_envs * agent.n_steps, callback=PhaseTimer(threads))  # warm-up: first calls, allocations
        rows["reference"].append(timed_learn(ref, reference_steps, threads))
        ours = make_ppo(env, agent)
        ours.learn(agent.n_envs * agent.n_steps, callback=PhaseTimer(threads))
        rows["ours"].append(timed_learn(ours, ours_steps, threads))
    med = {k: statistics.median(r[0] for r in v) for k, v in rows.items()}
    print(
        f"PPO benchmark, 16x16, 16 envs, n_steps {agent.n_steps}, {agent.n_epochs} epochs x {agent.n_minibatches} "
        f"minibatches, torch threads: 1 in rollouts, {threads} in updates, {repeats} repeats"
    )
    labels = {
        "reference": "reference: minigrid DummyVecEnv + the paper code's policy net",
        "ours": f"ours: sequence task, tdc reward, {agent.policy.net} net, goal {agent.policy.goal_input}",
    }
    for k, v in rows.items():
        rollout = statistics.median(r[1] / (r[1] + r[2]) for r in v)
        each = ", ".join(f"{r[0]:,.0f}" for r in v)
        print(
            f"  {labels[k]:90s} {med[k]:8,.0f} steps/s ({med[k] / med['reference']:5.1f}x)  "
            f"rollouts {rollout:.0%} / updates {1 - rollout:.0%} of the time  [{each}]"
        )
    print(f"  ours: setup (demos read, {env.env.seq.num_checkpoints:,} checkpoints embedded) {setup:.1f} s, once a run")
