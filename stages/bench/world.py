"""Benchmarks of the world and the task: demos, pairs, the env (`python -m stages.bench demos|pairs|env`)."""

from __future__ import annotations

import statistics
import time
from functools import partial
from pathlib import Path

import numpy as np

import stages  # noqa: F401


def bench_demos(repeats: int, mazes: int, workers: int) -> None:
    from stages.demos import generate_demos
    from stages.expert import MazeSolver
    from stages.params import DatasetParams, DemosParams

    MazeSolver.warm_up()
    worlds = {8: (1, 2), 16: (3, 6)}
    for size, (lo, hi) in worlds.items():
        rates = []
        for r in range(repeats):
            dataset = DatasetParams(grid_size=size, mazes=mazes, min_rooms=lo, max_rooms=hi, seed=100 + r)
            t = time.perf_counter()
            generate_demos(dataset, DemosParams(), workers=workers)
            rates.append(mazes / (time.perf_counter() - t))
        print(
            f"demos {size}x{size}: {statistics.median(rates):8.1f} mazes/s median of {repeats} "
            f"({', '.join(f'{x:.1f}' for x in rates)}), {workers} worker(s), {mazes} mazes each"
        )


def bench_pairs(repeats: int, dataset_name: str = "maze16_10k") -> None:
    import tempfile

    from stages.pairs import run_pairs
    from stages.params import load_params
    from stages.paths import DatasetPaths

    params = load_params()
    frames = DatasetPaths(dataset_name).frames
    if not frames.exists():
        raise SystemExit(f"{frames} missing: run `dvc repro demos@{dataset_name}` first")
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            run_pairs(params.dataset(dataset_name), params.pairs, frames, Path(tmp) / "pairs", Path(tmp) / "r.json")
            times.append(time.perf_counter() - t)
    n = params.pairs.sizes.train + params.pairs.sizes.val + params.pairs.sizes.test
    print(
        f"pairs {dataset_name}: {statistics.median(times):.1f} s median of {repeats} for {n} pairs "
        f"({', '.join(f'{x:.1f}' for x in times)}), oracle included"
    )


def _steps_per_second(env, actions: np.ndarray, seed: int) -> float:
    """Env steps (all envs counted) per second over `actions` [T, N], after a reset."""
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    return actions.size / (time.perf_counter() - t)


def random_conv_encoder(dim: int = 256):
    """A small conv net with random weights: uint8[N,W,W,3] → unit float32[N, dim]. ~0.06 ms a frame
    and ~0.25 ms a call on one thread, under a third of the TDC trunk's cost: with it the task's
    figure is mostly the environment's own."""
    import torch
    from torch import nn

    torch.manual_seed(0)
    embed = nn.ModuleList([nn.Embedding(11, 8), nn.Embedding(6, 8), nn.Embedding(4, 8)])
    net = nn.Sequential(
        nn.Conv2d(24, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
        nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(64 * 16, dim),
    )  # fmt: skip

    @torch.no_grad()
    def encode(frames: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.ascontiguousarray(frames)).long()
        x = torch.cat([e(x[..., c].clamp(max=e.num_embeddings - 1)) for c, e in enumerate(embed)], dim=-1)
        z = net(x.permute(0, 3, 1, 2))
        return nn.functional.normalize(z, dim=1).numpy()

    return encode


def tdc_network_encoder(params, grid_size: int = 16):
    """The stage's TDC network (params.tdc, random weights), as `embed` runs a trained one."""
    import torch

    from stages.encoders.files import Encoder, for_inference
    from stages.encoders.kinds import build_network
    from stages.encoders.networks import NetConfig

    t = params.tdc
    cfg = NetConfig("tdc", grid_size, t.channels, t.embedding_dim, t.downsample, classes=len(params.pairs.buckets))
    torch.manual_seed(0)
    device = torch.device("cpu")
    return Encoder(Path("(random TDC weights)"), cfg, for_inference(build_network(cfg), device), device, {})


#: The paper's PPO budget per run, in env steps: the sequence task's long-run figure covers one.
PPO_STEPS = 6_000_000


def _time_task(make_task, actions, chunks: int, seed: int) -> tuple[list[float], int, int]:
    """Seconds per chunk of a fresh task env over `chunks` draws of `actions()`, its reset in the first;
    and the frames encoded in the first chunk and in all."""
    env = make_task()  # fresh: its cache holds the checkpoints only
    spent, cold = [], 0
    for c in range(chunks):
        a = actions()  # drawn outside the timing
        t = time.perf_counter()
        if c == 0:
            env.reset(seed=seed)  # timed: it encodes maze 0's start room
        for row in a:
            env.step(row)
        spent.append(time.perf_counter() - t)
        if c == 0:
            cold = env.cache.frames_encoded
    return spent, cold, env.cache.frames_encoded


def bench_env(repeats: int, dataset_name: str = "maze16_1k") -> None:
    """Reference minigrid (sync, 64 envs) vs the batched env (64, 1024) on 16×16, and the sequence task.

    The sequence task's encoder runs once per distinct state, so its cost is up
    front: a fresh task env is timed over the paper's PPO budget (`PPO_STEPS`),
    its reset and every encoder call included, and over the first 3 000 steps
    of that run (cold cache) and the rest (warm) apart. Twice: with a cheap
    conv encoder (the environment's own speed) and with the TDC network.
    """
    import gymnasium
    import torch

    from stages.params import load_params
    from stages.paths import DatasetPaths
    from stages.task import MazeSequence, MazeSequenceEnv

    torch.set_num_threads(1)  # as the agent stage collects its rollouts
    name, seed, n, chunk = "MiniGrid-RoomsMaze-16x16-v0", 1234, 64, 3000
    rng = np.random.default_rng(0)
    runs = {
        "reference sync, 64 envs": (lambda: gymnasium.make_vec(name, n, vectorization_mode="sync"), n, 150),
        "batched, 64 envs": (lambda: gymnasium.make_vec(name, n, vectorization_mode="vector_entry_point"), n, chunk),
        "batched, 1024 envs": (
            lambda: gymnasium.make_vec(name, 1024, vectorization_mode="vector_entry_point"), 1024, 400
        ),
    }  # fmt: skip
    params = load_params()
    demos = DatasetPaths(dataset_name).demos
    if not demos.exists():
        raise SystemExit(f"{demos} missing: run `dvc repro demos@{dataset_name}` first")
    sequence = MazeSequence.from_demos(demos, 16, params.checkpoint_every)
    encoders = {"small conv encoder": random_conv_encoder(), "TDC network": tdc_network_encoder(params)}
    chunks = -(-PPO_STEPS // (chunk * n))  # timed apart, their actions drawn outside the timing
    total = chunks * chunk * n
    # Rows of the table: (label, steps/s of each repeat).
    rates: dict[str, list[float]] = {label: [] for label in runs}
    task_rows = {
        e: (
            f"sequence task, embedding reward, {e}: {total / 1e6:.1f} M steps",
            f"  {e}: the first {chunk * n:,} (cold cache)",
            f"  {e}: the rest (warm cache)",
        )
        for e in encoders
    }
    rates.update({label: [] for labels in task_rows.values() for label in labels})
    encoded: dict[str, list[tuple[int, int]]] = {e: [] for e in encoders}
    for r in range(repeats):
        for label, (make, envs, steps) in runs.items():
            env = make()
            env.reset(seed=seed)  # built and warmed outside the timing (numba compiles or loads its cache)
            env.step(np.zeros(envs, dtype=np.int64))
            rates[label].append(_steps_per_second(env, rng.integers(0, 7, size=(steps, envs)), seed + r))
        for e, encoder in encoders.items():
            make_task = partial(MazeSequenceEnv, sequence, n, "embedding", encoder, params.task)
            make_task().step(np.zeros(n, dtype=np.int64))  # compiles the task's kernels (or loads them)
            spent, cold, frames = _time_task(make_task, lambda: rng.integers(0, 7, size=(chunk, n)), chunks, seed + r)
            all_steps, first, rest = task_rows[e]
            rates[all_steps].append(total / sum(spent))
            rates[first].append(chunk * n / spent[0])
            rates[rest].append((total - chunk * n) / sum(spent[1:]))
            encoded[e].append((cold, frames))
    ref = statistics.median(rates["reference sync, 64 envs"])
    print(f"env benchmark, 16x16 mazes (reset seed {seed}: the same first 64 mazes), random actions, {repeats} repeats")
    for label, xs in rates.items():
        med = statistics.median(xs)
        each = ", ".join(f"{x:,.0f}" for x in xs)
        print(f"  {label:62s} {med:12,.0f} steps/s median ({med / ref:7.1f}x reference)  [{each}]")
    print(
        f"  sequence task: 64 envs, {dataset_name}, checkpoint_every={params.checkpoint_every}, "
        f"{sequence.num_checkpoints} checkpoints, a fresh env per run; the encoders' weights are random"
    )
    for e, counts in encoded.items():
        print(f"  states encoded per run with the {e} (in the first {chunk} steps, in all): {counts}")
