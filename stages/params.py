"""Typed, validated parameters: one dataclass per section of `params.yaml`.

`load_params()` checks the whole file before any stage writes anything: an
unknown key, a wrong type or an impossible value raises `ParamsError` naming the
key and what is allowed. Each field's docstring-like `help` says what it does;
ranges live beside the field (`spec(...)`), cross-field rules in `check()`.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from stages.world.maze import max_rooms


class ParamsError(ValueError):
    """A parameter is missing, unknown, of the wrong type or out of range."""


def spec(default: Any = dataclasses.MISSING, *, lo=None, hi=None, choices=None, help: str = ""):
    """A dataclass field with its allowed range (`lo ≤ v ≤ hi`) or `choices`."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "help": help}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class DatasetParams:
    """One demonstration dataset: a set of mazes and the expert's video of them."""

    grid_size: int = spec(choices=(8, 16), help="N of the N×N grid (a registered MiniGrid-RoomsMaze-NxN-v0)")
    mazes: int = spec(lo=1, hi=1_000_000, help="number of mazes (demos) in the video")
    min_rooms: int = spec(lo=1, help="fewest rooms per maze")
    max_rooms: int = spec(lo=1, help="most rooms per maze")
    seed: int = spec(lo=0, hi=2**31 - 1, help="maze i is reset(seed=seed·1e6 + i); also seeds the expert")

    def check(self, where: str) -> None:
        cap = max_rooms(self.grid_size)
        if self.max_rooms > cap:
            raise ParamsError(
                f"{where}.max_rooms = {self.max_rooms}: "
                f"at most {cap} rooms fit a {self.grid_size}x{self.grid_size} grid"
            )
        if self.min_rooms > self.max_rooms:
            raise ParamsError(f"{where}.min_rooms = {self.min_rooms} exceeds max_rooms = {self.max_rooms}")

    def maze_seed(self, i: int) -> int:
        """The gymnasium reset seed of maze i."""
        return self.seed * 1_000_000 + i


@dataclass(frozen=True)
class DemosParams:
    """Stage `demos`: the expert's demonstration video of each dataset."""

    random_prefix: int = spec(0, lo=0, hi=50, help="random actions before the expert's plan (never onto the goal)")
    image_mazes: int = spec(
        100, lo=0, help="mazes (from the first) whose frames get a rendered PNG in demos.mcap; keeps the file small"
    )
    image_tile_px: int = spec(8, lo=1, hi=64, help="pixels per grid cell of those renders")


@dataclass(frozen=True)
class SplitSizes:
    """Frame pairs per split (the paper: 500 000 / 100 000 / 100 000)."""

    train: int = spec(500_000, lo=1, hi=100_000_000, help="training pairs")
    val: int = spec(100_000, lo=1, hi=100_000_000, help="validation pairs")
    test: int = spec(100_000, lo=1, hi=100_000_000, help="test pairs")


@dataclass(frozen=True)
class SplitFractions:
    """Share of the mazes (a contiguous block of the video each) per split, for `split: maze`."""

    train: float = spec(0.8, lo=0.0, hi=1.0, help="fraction of mazes for training pairs")
    val: float = spec(0.1, lo=0.0, hi=1.0, help="fraction of mazes for validation pairs")
    test: float = spec(0.1, lo=0.0, hi=1.0, help="fraction of mazes for test pairs")

    def check(self, where: str) -> None:
        total = self.train + self.val + self.test
        if abs(total - 1.0) > 1e-9:
            raise ParamsError(f"{where}: train + val + test = {total:g}, must sum to 1")


@dataclass(frozen=True)
class PairsParams:
    """Stage `pairs`: frame pairs of the expert video labelled by time-difference bucket."""

    sizes: SplitSizes = spec(SplitSizes(), help="pairs per split")
    buckets: list[list[int]] = spec(
        [[0], [1], [2], [3, 4], [5, 10]], help="time-difference buckets: [d] or [lo, hi] (inclusive), ascending"
    )
    cross_maze: bool = spec(True, help="may a pair straddle consecutive mazes (the paper's flattened video)?")
    split: str = spec("maze", choices=("maze", "video"), help="maze: disjoint mazes per split; video: one video")
    fractions: SplitFractions = spec(SplitFractions(), help="maze shares of the splits (split: maze)")
    shard_rows: int = spec(100_000, lo=1000, hi=10_000_000, help="rows per Parquet shard")
    seed: int = spec(0, lo=0, hi=2**31 - 1, help="seeds the sampling")

    def check(self, where: str) -> None:
        if not self.buckets:
            raise ParamsError(f"{where}.buckets: at least one bucket is needed")
        previous = -1
        for i, b in enumerate(self.buckets):
            if len(b) not in (1, 2) or b[0] < 0 or b[-1] < b[0]:
                raise ParamsError(f"{where}.buckets[{i}] = {b}: must be [d] or [lo, hi] with 0 <= lo <= hi")
            if b[0] <= previous:
                raise ParamsError(
                    f"{where}.buckets[{i}] = {b}: overlaps or precedes the bucket before it (buckets ascend, disjoint)"
                )
            previous = b[-1]

    @property
    def bucket_ranges(self) -> list[tuple[int, int]]:
        """Each bucket as an inclusive (lo, hi)."""
        return [(b[0], b[-1]) for b in self.buckets]


@dataclass(frozen=True)
class TaskParams:
    """The maze-sequence task (stages/task/sequence.py): the agent replays the video's mazes in order."""

    tau: float = spec(
        1e-6, lo=0.0, help="a checkpoint pays when ‖φ(obs) − φ(checkpoint)‖₂ < tau (the paper: 1e-6, i.e. same state)"
    )
    time_limit: int = spec(
        100, lo=1, hi=100_000, help="the episode ends if the next checkpoint (sparse: goal) takes longer than this"
    )
    goal_reward: float = spec(
        0.0, lo=0.0, help="embedding reward: paid on top for each maze goal reached (the paper: none)"
    )
    embed_batch: int = spec(4096, lo=1, hi=1_000_000, help="frames per encoder call (memory, not results)")


@dataclass(frozen=True)
class AnalysisParams:
    """Stage `analysis`: embedding distance against temporal distance (the paper's Table 2)."""

    mazes: int = spec(
        200, lo=1, hi=1_000_000, help="mazes drawn per split for k and the within-maze pairs (the paper: 200)"
    )
    triplets_per_maze: int = spec(100_000, lo=1, hi=100_000_000, help="triplets per maze for k (the paper: 100 000)")
    pairs: int = spec(100_000, lo=2, hi=100_000_000, help="pairs per pair set for ρ (the paper: 100 000)")
    pca_mazes: int = spec(4, lo=1, hi=100, help="test mazes drawn in the PCA picture")
    seed: int = spec(0, lo=0, hi=2**31 - 1, help="seeds the draws of mazes, triplets and pairs")


@dataclass(frozen=True)
class PolicyParams:
    """The agent's network (stages/agent/policy.py): sized so that it does not make PPO slow on a CPU."""

    net: str = spec("patch", choices=("patch", "conv"), help="patch: 2×2 patches → Linear, twice; conv: 3 convs")
    channels: list[int] = spec([32, 64], help="widths C1, C2 of the grid net's two levels")
    hidden: int = spec(128, lo=1, hi=65536, help="the grid's features: flatten → Linear → this")
    goal_features: int = spec(64, lo=1, hi=65536, help="the goal embedding's features: Linear → this")
    net_arch: list[int] = spec([64], help="SB3's policy and value MLPs after the features, each layer's width")
    precision: str = spec(
        "auto", choices=("auto", "fp32", "bf16"), help="the extractor's matmuls; auto: bf16 on bf16 units"
    )

    def check(self, where: str) -> None:
        if len(self.channels) != 2 or min(self.channels) < 1:
            raise ParamsError(f"{where}.channels = {self.channels}: must be two positive widths")
        if any(w < 1 for w in self.net_arch):
            raise ParamsError(f"{where}.net_arch = {self.net_arch}: widths must be positive")


@dataclass(frozen=True)
class AgentParams:
    """Stage `agent`: stable-baselines3 PPO on the maze sequence. Defaults are the paper's §4.2 (lr,
    clipping, 16 envs, GAE) and, where it is silent, the Atari recipe of the PPO code it ran
    (ikostrikov/pytorch-a2c-ppo-acktr), except the budget."""

    datasets: list[str] = spec([], help="datasets whose agents the stage trains (params.yaml: the two of 10 000 mazes)")
    total_timesteps: int = spec(
        1_000_000, lo=1, hi=10**10, help="env steps per run, all envs counted (the paper: 6 000 000)"
    )
    n_envs: int = spec(16, lo=1, hi=4096, help="parallel envs (the paper: 16 processes)")
    n_steps: int = spec(128, lo=1, hi=100_000, help="steps per env per rollout (recipe)")
    n_epochs: int = spec(4, lo=1, hi=1000, help="PPO epochs per rollout (recipe)")
    n_minibatches: int = spec(4, lo=1, hi=100_000, help="minibatches per epoch (recipe)")
    learning_rate: float = spec(2.5e-4, lo=0.0, hi=1.0, help="Adam, decayed linearly to 0 (the paper)")
    clip_range: float = spec(0.1, lo=0.0, hi=10.0, help="PPO clip ε (the paper's 'gradient clipping at 0.1')")
    ent_coef: float = spec(0.01, lo=0.0, hi=10.0, help="entropy bonus (recipe)")
    vf_coef: float = spec(0.5, lo=0.0, hi=100.0, help="value loss weight (recipe)")
    max_grad_norm: float = spec(0.5, lo=0.0, hi=1e6, help="gradient norm clip (recipe)")
    gamma: float = spec(0.99, lo=0.0, hi=1.0, help="discount (recipe)")
    gae_lambda: float = spec(0.95, lo=0.0, hi=1.0, help="GAE λ (the paper uses GAE; λ from the recipe)")
    policy: PolicyParams = spec(PolicyParams(), help="the policy network")
    save_every: int = spec(50, lo=1, hi=10**9, help="rollouts between resumable checkpoints")
    device: str = spec("cpu", choices=("auto", "cpu", "cuda"), help="cpu: a network this small is faster on it")
    threads: int = spec(
        0, lo=0, hi=512, help="torch threads of the updates (rollouts take one); 0 = one per core. 1 to run 2 at once"
    )
    seed: int = spec(0, lo=0, hi=2**31 - 1, help="seeds the weights, the action sampling and minibatches")

    def check(self, where: str) -> None:
        if (self.n_envs * self.n_steps) % self.n_minibatches:
            rollout = self.n_envs * self.n_steps
            raise ParamsError(f"{where}.n_minibatches = {self.n_minibatches}: must divide n_envs × n_steps = {rollout}")
        if len(set(self.datasets)) != len(self.datasets):
            raise ParamsError(f"{where}.datasets = {self.datasets}: lists a dataset twice")

    @property
    def batch_size(self) -> int:
        """SB3's minibatch size."""
        return self.n_envs * self.n_steps // self.n_minibatches


@dataclass(frozen=True)
class EvaluateParams:
    """Stage `evaluate`: each trained agent rolled out on its training sequence and on held-out mazes."""

    seeds: int = spec(3, lo=0, hi=1000, help="runs with sampled actions per condition, besides the deterministic one")
    train_mazes: int = spec(
        200, lo=1, hi=1_000_000, help="mazes of the training sequence played (an agent solving them all stops there)"
    )
    heldout_mazes: int = spec(50, lo=1, hi=1_000_000, help="test-split mazes played (fewer if the split has fewer)")
    gif_mazes: int = spec(3, lo=0, hi=100, help="agent.gif: this many training mazes, then as many held-out ones")
    image_tile_px: int = spec(8, lo=1, hi=64, help="pixels per cell of rollouts.mcap's images and agent.gif")
    seed: int = spec(0, lo=0, hi=2**31 - 1, help="seeds the sampled actions")


@dataclass(frozen=True)
class EncoderParams:
    """Training of an encoder (stages tdc and vae); the defaults are the paper's §4.2."""

    epochs: int = spec(15, lo=1, hi=10_000, help="passes of `epoch_size` samples (the paper: 15)")
    epoch_size: int = spec(
        0, lo=0, hi=100_000_000, help="samples (tdc: pairs, vae: frames) per epoch; 0 = the whole train split"
    )
    batch_size: int = spec(128, lo=2, hi=65536, help="samples per optimiser step (the paper: 128)")
    lr: float = spec(1e-4, lo=1e-7, hi=1.0, help="Adam learning rate; onecycle: its peak (the paper: 1e-4)")
    schedule: str = spec(
        "constant", choices=("constant", "onecycle"),
        help="onecycle: linear warm-up from lr/25 to lr, then cosine decay to lr/1e4 (the paper: constant)",
    )  # fmt: skip
    warmup: float = spec(0.15, lo=0.0, hi=1.0, help="onecycle: the share of the steps spent warming up")
    patience: int = spec(10, lo=1, hi=10_000, help="stop after this many epochs without a better val score")
    channels: int = spec(64, lo=2, hi=1024, help="conv width C of the trunk (blocks: C/2, C, C, then residual C)")
    downsample: str = spec("maxpool", choices=("maxpool", "stride"), help="how blocks 2 and 3 halve the grid")
    device: str = spec("auto", choices=("auto", "cpu", "cuda"), help="auto: CUDA when present, else CPU")
    precision: str = spec(
        "auto", choices=("auto", "fp32", "bf16"), help="auto: bf16 autocast where the hardware has bf16 units"
    )
    threads: int = spec(0, lo=0, hi=512, help="torch CPU threads; 0 = auto: one per core, one for 8x8 grids")
    val_size: int = spec(
        0, lo=0, hi=100_000_000, help="val pairs scored after each epoch (their first rows); 0 = all (the paper)"
    )
    eval_batch_size: int = spec(2048, lo=1, hi=1_000_000, help="samples per evaluation call (memory, not results)")
    seed: int = spec(0, lo=0, hi=2**31 - 1, help="seeds the weights and the batch order")

    def check(self, where: str) -> None:
        if self.channels % 2:
            raise ParamsError(f"{where}.channels = {self.channels}: must be even (the first block has C/2)")


@dataclass(frozen=True)
class TdcParams(EncoderParams):
    """Stage `tdc`: the temporal-distance classifier; its trunk is the TDC embedding."""

    embedding_dim: int = spec(256, lo=1, hi=65536, help="size of φ(obs) (the paper: 256)")


@dataclass(frozen=True)
class VaeParams(EncoderParams):
    """Stage `vae`: the baseline encoder; its latent mean is the VAE embedding."""

    latent_dim: int = spec(32, lo=1, hi=65536, help="latent size (the paper: 32)")
    # The paper gives no learning rate for its VAE; at the TDC's 1e-4 it learns far
    # slower (8×8 ×1k, 4 epochs: test −ELBO 76 vs 28 at 1e-3).
    lr: float = spec(1e-3, lo=1e-7, hi=1.0, help="Adam learning rate (the paper gives none for the VAE)")
    kl_warmup_epochs: int = spec(
        3, lo=0, hi=10_000, help="KL weight ramps 1/(n+1), 2/(n+1), ... to 1 over the first n epochs; 0 = none"
    )
    agent_weight: float = spec(
        1.0, lo=1.0, hi=1e6, help="training weight of the agent cell's reconstruction; 1 = the plain ELBO"
    )


@dataclass(frozen=True)
class Params:
    """The whole `params.yaml`."""

    checkpoint_every: int = spec(4, lo=1, help="frames of the expert video between two reward checkpoints")
    datasets: dict[str, DatasetParams] = spec({}, help="named demonstration datasets")
    demos: DemosParams = spec(DemosParams(), help="stage demos")
    pairs: PairsParams = spec(PairsParams(), help="stage pairs")
    task: TaskParams = spec(TaskParams(), help="the maze-sequence task the agent plays")
    tdc: TdcParams = spec(TdcParams(), help="stage tdc")
    vae: VaeParams = spec(VaeParams(), help="stage vae")
    analysis: AnalysisParams = spec(AnalysisParams(), help="stage analysis")
    agent: AgentParams = spec(AgentParams(), help="stage agent")
    evaluate: EvaluateParams = spec(EvaluateParams(), help="stage evaluate")

    def check(self, where: str) -> None:
        if not self.datasets:
            raise ParamsError("datasets: at least one dataset is needed")
        for name in self.datasets:
            if not name.replace("_", "").replace("-", "").isalnum():
                raise ParamsError(f"datasets.{name}: names may hold letters, digits, '_' and '-' only")
        unknown = [name for name in self.agent.datasets if name not in self.datasets]
        if unknown:
            raise ParamsError(f"agent.datasets: {unknown} not in datasets; known: {sorted(self.datasets)}")

    def dataset(self, name: str) -> DatasetParams:
        if name not in self.datasets:
            raise ParamsError(f"datasets.{name}: no such dataset; known: {sorted(self.datasets)}")
        return self.datasets[name]


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        return build(tp, value, where)
    if origin is dict:
        if not isinstance(value, dict):
            raise ParamsError(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
        _, vt = typing.get_args(tp)
        return {str(k): _convert(v, vt, f"{where}.{k}") for k, v in value.items()}
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ParamsError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        (it,) = typing.get_args(tp)
        return [_convert(v, it, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (tp,) = [a for a in args if a is not type(None)]
        return _convert(value, tp, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamsError(f"{where}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if tp in (bool, str):
        if not isinstance(value, tp):
            raise ParamsError(f"{where}: expected {tp.__name__}, got {type(value).__name__} {value!r}")
        return value
    raise TypeError(f"unsupported parameter type {tp!r} at {where}")


def build(cls, raw: Any, where: str):
    """Instantiate dataclass `cls` from a YAML mapping, validating every field."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ParamsError(f"{where}: expected a mapping, got {type(raw).__name__} {raw!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise ParamsError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(fields)}")
    values = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ParamsError(f"{key}: missing (required)")
            continue
        v = _convert(raw[name], hints[name], key)
        lo, hi, choices = f.metadata.get("lo"), f.metadata.get("hi"), f.metadata.get("choices")
        if choices is not None and v not in choices:
            raise ParamsError(f"{key} = {v!r}: must be one of {list(choices)}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
            raise ParamsError(f"{key} = {v!r}: must be in {rng}")
        values[name] = v
    obj = cls(**values)
    if hasattr(obj, "check"):
        obj.check(where or "params")
    return obj


def parse_params(raw: Any) -> Params:
    """Validate an already-loaded mapping (as read from params.yaml)."""
    return build(Params, raw, "")


def load_params(path: str | Path = "params.yaml") -> Params:
    path = Path(path)
    if not path.exists():
        raise ParamsError(f"{path}: parameters file not found")
    with path.open() as f:
        try:
            raw = yaml.safe_load(f)
        except yaml.YAMLError as e:
            raise ParamsError(f"{path}: not valid YAML: {e}") from e
    return parse_params(raw)


def stage_parser(doc: str | None) -> argparse.ArgumentParser:
    """The command line every per-dataset stage takes: `python -m stages.<stage> <dataset> [--params F]`."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", help="a key of `datasets` in params.yaml")
    parser.add_argument("--params", default="params.yaml")
    return parser
