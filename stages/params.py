"""Typed, validated parameters: one pydantic model per section of `params.yaml`.

`load_params()` checks the whole file before any stage writes anything: an
unknown key, a wrong type or an impossible value raises `ParamsError` naming the
key, the value and what is allowed. Each field's `description` is its help; ranges
and choices live in its type, cross-field rules in a `_check` validator.
"""

from __future__ import annotations

import argparse
import typing
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from stages.errors import InputError
from stages.world.maze import max_rooms


class ParamsError(InputError, ValueError):
    """A parameter is missing, unknown, of the wrong type or out of range."""


class Section(BaseModel):
    """A section of params.yaml: unknown keys, type coercion (bar int → float) and changes after load are errors."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class DatasetParams(Section):
    """One demonstration dataset: a set of mazes and the expert's video of them."""

    grid_size: Literal[8, 16] = Field(description="N of the N×N grid (a registered MiniGrid-RoomsMaze-NxN-v0)")
    mazes: int = Field(ge=1, le=1_000_000, description="number of mazes (demos) in the video")
    min_rooms: int = Field(ge=1, description="fewest rooms per maze")
    max_rooms: int = Field(ge=1, description="most rooms per maze")
    seed: int = Field(ge=0, le=2**31 - 1, description="maze i is reset(seed=seed·1e6 + i); also seeds the expert")

    @model_validator(mode="after")
    def _check(self):
        cap = max_rooms(self.grid_size)
        if self.max_rooms > cap:
            raise ValueError(
                f"max_rooms = {self.max_rooms}: at most {cap} rooms fit a {self.grid_size}x{self.grid_size} grid"
            )
        if self.min_rooms > self.max_rooms:
            raise ValueError(f"min_rooms = {self.min_rooms} exceeds max_rooms = {self.max_rooms}")
        return self

    def maze_seed(self, i: int) -> int:
        """The gymnasium reset seed of maze i."""
        return self.seed * 1_000_000 + i


class DemosParams(Section):
    """Stage `demos`: the expert's demonstration video of each dataset."""

    random_prefix: int = Field(
        0, ge=0, le=50, description="random actions before the expert's plan (never to the goal)"
    )
    image_mazes: int = Field(100, ge=0, description="first mazes whose frames get a PNG in demos.mcap")
    image_tile_px: int = Field(8, ge=1, le=64, description="pixels per grid cell of those renders")


class SplitSizes(Section):
    """Frame pairs per split (the paper: 500 000 / 100 000 / 100 000)."""

    train: int = Field(500_000, ge=1, le=100_000_000, description="training pairs")
    val: int = Field(100_000, ge=1, le=100_000_000, description="validation pairs")
    test: int = Field(100_000, ge=1, le=100_000_000, description="test pairs")


class SplitFractions(Section):
    """Share of the mazes (a contiguous block of the video each) per split, for `split: maze`."""

    train: float = Field(0.8, ge=0.0, le=1.0, description="fraction of mazes for training pairs")
    val: float = Field(0.1, ge=0.0, le=1.0, description="fraction of mazes for validation pairs")
    test: float = Field(0.1, ge=0.0, le=1.0, description="fraction of mazes for test pairs")


class PairsParams(Section):
    """Stage `pairs`: frame pairs of the expert video labelled by time-difference bucket."""

    sizes: SplitSizes = Field(SplitSizes(), description="pairs per split")
    buckets: list[list[int]] = Field(
        [[0], [1], [2], [3, 4], [5, 10]], description="time-difference buckets: [d] or [lo, hi] (inclusive), ascending"
    )
    cross_maze: bool = Field(True, description="may a pair straddle consecutive mazes (the paper's flattened video)?")
    split: Literal["maze", "video"] = Field("maze", description="maze: disjoint mazes per split; video: one video")
    fractions: SplitFractions = Field(SplitFractions(), description="maze shares of the splits (split: maze)")
    shard_rows: int = Field(100_000, ge=1000, le=10_000_000, description="rows per Parquet shard")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeds the sampling")

    @model_validator(mode="after")
    def _check(self):
        total = self.fractions.train + self.fractions.val + self.fractions.test
        if abs(total - 1.0) > 1e-9:
            raise ValueError(f"fractions: train + val + test = {total:g}, must sum to 1")
        if not self.buckets:
            raise ValueError("buckets: at least one bucket is needed")
        previous = -1
        for i, b in enumerate(self.buckets):
            if len(b) not in (1, 2) or b[0] < 0 or b[-1] < b[0]:
                raise ValueError(f"buckets[{i}] = {b}: must be [d] or [lo, hi] with 0 <= lo <= hi")
            if b[0] <= previous:
                raise ValueError(
                    f"buckets[{i}] = {b}: overlaps or precedes the bucket before it (buckets ascend, disjoint)"
                )
            previous = b[-1]
        return self

    @property
    def bucket_ranges(self) -> list[tuple[int, int]]:
        """Each bucket as an inclusive (lo, hi)."""
        return [(b[0], b[-1]) for b in self.buckets]


class TaskParams(Section):
    """The maze-sequence task (stages/task/): the agent replays the video's mazes in order."""

    tau: float = Field(1e-6, ge=0.0, description="pay when ‖φ(obs) − φ(checkpoint)‖₂ < tau (the paper: 1e-6)")
    tau_fraction: float | None = Field(
        None, gt=0.0, le=100.0,
        description="τ = this × the encoder's median distance between consecutive frames (null: tau as given)",
    )  # fmt: skip
    embedding_norm: Literal["none", "unit"] = Field(
        "none", description="unit: compare embeddings mean-centred and L2-normalised (the paper's code); none: raw"
    )
    window: int = Field(1, ge=1, le=1000, description="any of the next `window` checkpoints pays (the paper: 1)")
    start: Literal["first", "random", "frontier"] = Field(
        "first",
        description="where episodes begin: maze 0 (the paper), a maze drawn from the train split, or (frontier) "
        "one drawn from maze 0 to the furthest the env has entered",
    )
    shaping: float = Field(
        0.0, ge=0.0, le=100.0, description="potential-based shaping γΦ(s′) − Φ(s), Φ = −‖φ(s) − φ(goal)‖ (0: off)"
    )
    shaping_per_step: float | None = Field(
        None, gt=0.0, le=100.0,
        description="shaping = this ÷ the encoder's median distance between consecutive frames: what a median "
        "step towards the next checkpoint pays, alike for any encoder's scale (null: shaping as given)",
    )  # fmt: skip
    observe_state: bool = Field(False, description="the policy also sees φ(s), its own state's embedding")
    observe_action: bool = Field(
        False, description="the policy also sees its own previous action (one-hot; none on a maze's first step)"
    )
    goal_checkpoints: bool = Field(
        False, description="each maze's last frame (the agent on its goal) is a checkpoint too (the paper: no)"
    )
    goal_frame: bool = Field(
        False, description="the policy also sees the next checkpoint's frame of the expert video, not only its φ"
    )
    actions: Literal["all", "maze"] = Field(
        "all",
        description="the policy's actions: all, minigrid's seven; maze, left, right, forward and toggle "
        "(the paper's moves and door actions: pickup, drop and done do nothing in these mazes)",
    )
    time_limit: int = Field(100, ge=1, le=100_000, description="steps allowed to the next checkpoint (sparse: goal)")
    goal_reward: float = Field(0.0, ge=0.0, description="embedding reward: extra pay per maze goal (the paper: none)")
    embed_batch: int = Field(4096, ge=1, le=1_000_000, description="frames per encoder call (memory, not results)")

    @model_validator(mode="after")
    def _check(self):
        if self.shaping > 0 and self.shaping_per_step is not None:
            raise ValueError(
                f"task.shaping = {self.shaping} and task.shaping_per_step = {self.shaping_per_step}: give one"
            )
        return self


class AnalysisParams(Section):
    """Stage `analysis`: embedding distance against temporal distance (the paper's Table 2)."""

    mazes: int = Field(
        200, ge=1, le=1_000_000, description="mazes per split for k and within-maze pairs (the paper: 200)"
    )
    triplets_per_maze: int = Field(
        100_000, ge=1, le=100_000_000, description="triplets per maze for k (the paper: 100k)"
    )
    pairs: int = Field(100_000, ge=2, le=100_000_000, description="pairs per pair set for ρ (the paper: 100 000)")
    pca_mazes: int = Field(4, ge=1, le=100, description="test mazes drawn in the PCA picture")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeds the draws of mazes, triplets and pairs")


class PolicyParams(Section):
    """The agent's network (stages/agent/policy.py): sized so that it does not make PPO slow on a CPU."""

    net: Literal["patch", "conv", "paper"] = Field(
        "patch",
        description="patch: 2×2 patches → Linear, twice; conv: 3 convs; paper: the paper code's 3 stride-2 convs",
    )
    channels: list[int] | None = Field(
        None, description="the grid net's widths (paper: 3, else 2); null = the net's own"
    )
    hidden: int | None = Field(None, ge=1, le=65536, description="flatten → Linear → this; null = the net's own")
    goal_features: int = Field(64, ge=1, le=65536, description="goal_input concat: the goal's Linear → this")
    goal_input: Literal["concat", "gru", "none"] = Field(
        "concat",
        description="concat: goal features beside the grid's; gru: the goal sets a GRU cell's state (the paper); "
        "none: no goal input (a control)",
    )
    goal_norm: Literal["none", "unit"] = Field("unit", description="unit: mean-centred, L2-normalised (the paper's)")
    view: Literal["grid", "egocentric"] = Field(
        "grid", description="grid: the maze as it is (the paper); egocentric: turned and centred on the agent"
    )
    net_arch: list[int] = Field([64], description="SB3's policy and value MLPs after the features, each layer's width")
    action_floor: float = Field(
        0.0, ge=0.0, lt=1.0, description="ε: the policy is (1 − ε)·softmax + ε/A, each action at least ε/A (0: off)"
    )
    precision: Literal["auto", "fp32", "bf16"] = Field("auto", description="auto: bf16 on bf16 units")

    @model_validator(mode="after")
    def _check(self):
        if self.channels is not None:
            n = 3 if self.net == "paper" else 2
            if len(self.channels) != n or min(self.channels) < 1:
                raise ValueError(f"channels = {self.channels}: net {self.net} takes {n} positive widths (or null)")
        if any(w < 1 for w in self.net_arch):
            raise ValueError(f"net_arch = {self.net_arch}: widths must be positive")
        return self


class AgentParams(Section):
    """Stage `agent`: stable-baselines3 PPO on the maze sequence. Defaults are the paper's §4.2 (lr,
    clipping, 16 envs, GAE) and, where it is silent, the Atari recipe of the PPO code it ran
    (ikostrikov/pytorch-a2c-ppo-acktr), except the budget."""

    datasets: list[str] = Field([], description="datasets whose agents the stage trains")
    total_timesteps: int = Field(1_000_000, ge=1, le=10**10, description="env steps per run, all envs (the paper: 6 M)")
    n_envs: int = Field(16, ge=1, le=4096, description="parallel envs (the paper: 16 processes)")
    n_steps: int = Field(128, ge=1, le=100_000, description="steps per env per rollout (recipe)")
    n_epochs: int = Field(4, ge=1, le=1000, description="PPO epochs per rollout (recipe)")
    n_minibatches: int = Field(4, ge=1, le=100_000, description="minibatches per epoch (recipe)")
    learning_rate: float = Field(2.5e-4, ge=0.0, le=1.0, description="Adam, decayed linearly to 0 (the paper)")
    clip_range: float = Field(0.1, ge=0.0, le=10.0, description="PPO clip ε (the paper's 'gradient clipping at 0.1')")
    ent_coef: float = Field(0.01, ge=0.0, le=10.0, description="entropy bonus (recipe); its floor under entropy_target")
    entropy_target: float | None = Field(
        None, ge=0.0, le=10.0,
        description="nats: the entropy bonus rises while the policy's entropy is below it (null: ent_coef constant)",
    )  # fmt: skip
    vf_coef: float = Field(0.5, ge=0.0, le=100.0, description="value loss weight (SB3's; the paper's code: 1)")
    truncation: Literal["bootstrap", "terminal"] = Field(
        "bootstrap", description="a time-limit end: bootstrapped from the value, or terminal (the paper's code)"
    )
    max_grad_norm: float = Field(0.5, ge=0.0, le=1e6, description="gradient norm clip (recipe)")
    gamma: float = Field(0.99, ge=0.0, le=1.0, description="discount (recipe)")
    gae_lambda: float = Field(0.95, ge=0.0, le=1.0, description="GAE λ (the paper uses GAE; λ from the recipe)")
    policy: PolicyParams = Field(PolicyParams(), description="the policy network")
    save_every: int = Field(50, ge=1, le=10**9, description="rollouts between resume files")
    heldout_every: int = Field(
        50,
        ge=0,
        le=10**9,
        description="rollouts between plays of held-out mazes (curves.tsv heldout_solved); 0 = never",
    )
    heldout_mazes: int = Field(20, ge=1, le=10_000, description="test-split mazes those plays cover, one by one")
    device: Literal["auto", "cpu", "cuda"] = Field("cpu", description="cpu: a network this small is faster on it")
    threads: int = Field(0, ge=0, le=512, description="torch threads of the updates; 0 = one per core")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeds the weights, the action sampling and minibatches")

    @model_validator(mode="after")
    def _check(self):
        if (self.n_envs * self.n_steps) % self.n_minibatches:
            rollout = self.n_envs * self.n_steps
            raise ValueError(f"n_minibatches = {self.n_minibatches}: must divide n_envs × n_steps = {rollout}")
        if len(set(self.datasets)) != len(self.datasets):
            raise ValueError(f"datasets = {self.datasets}: lists a dataset twice")
        return self

    @property
    def batch_size(self) -> int:
        """SB3's minibatch size."""
        return self.n_envs * self.n_steps // self.n_minibatches


class EvaluateParams(Section):
    """Stage `evaluate`: each trained agent rolled out on its training sequence and on held-out mazes."""

    seeds: int = Field(3, ge=0, le=1000, description="sampled-action runs besides the deterministic one")
    train_mazes: int = Field(200, ge=1, le=1_000_000, description="training-sequence mazes played")
    heldout_mazes: int = Field(50, ge=1, le=1_000_000, description="test-split mazes played (at most)")
    gif_mazes: int = Field(3, ge=0, le=100, description="agent.gif: this many training, then held-out mazes")
    image_tile_px: int = Field(8, ge=1, le=64, description="pixels per cell of rollouts.mcap's images and agent.gif")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeds the sampled actions")


class EncoderParams(Section):
    """Training of an encoder (stages tdc and vae); the defaults are the paper's §4.2."""

    epochs: int = Field(15, ge=1, le=10_000, description="passes of `epoch_size` samples (the paper: 15)")
    epoch_size: int = Field(0, ge=0, le=100_000_000, description="pairs (vae: frames) per epoch; 0 = all")
    batch_size: int = Field(128, ge=2, le=65536, description="samples per optimiser step (the paper: 128)")
    lr: float = Field(1e-4, ge=1e-7, le=1.0, description="Adam learning rate; onecycle: its peak (the paper: 1e-4)")
    schedule: Literal["constant", "onecycle"] = Field(
        "constant",
        description="onecycle: linear warm-up from lr/25 to lr, then cosine decay to lr/1e4 (the paper: constant)",
    )
    warmup: float = Field(0.15, ge=0.0, le=1.0, description="onecycle: the share of the steps spent warming up")
    patience: int = Field(10, ge=1, le=10_000, description="stop after this many epochs without a better val score")
    channels: int = Field(64, ge=2, le=1024, description="conv width C of the trunk (blocks C/2, C, C, residual C)")
    downsample: Literal["maxpool", "stride"] = Field("maxpool", description="how blocks 2 and 3 halve the grid")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto: CUDA when present, else CPU")
    precision: Literal["auto", "fp32", "bf16"] = Field("auto", description="auto: bf16 autocast on bf16 hardware")
    threads: int = Field(0, ge=0, le=512, description="torch CPU threads; 0 = auto: one per core, one for 8x8 grids")
    val_size: int = Field(0, ge=0, le=100_000_000, description="first val pairs scored per epoch; 0 = all (the paper)")
    eval_batch_size: int = Field(2048, ge=1, le=1_000_000, description="samples per evaluation call (memory only)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeds the weights and the batch order")

    @model_validator(mode="after")
    def _check(self):
        if self.channels % 2:
            raise ValueError(f"channels = {self.channels}: must be even (the first block has C/2)")
        return self


class TdcParams(EncoderParams):
    """Stage `tdc`: the temporal-distance classifier; its trunk is the TDC embedding."""

    embedding_dim: int = Field(256, ge=1, le=65536, description="size of φ(obs) (the paper: 256)")
    augment: Literal["none", "dihedral"] = Field(
        "none", description="dihedral: each train pair under one of the grid's 8 rotations/mirrors (the paper: none)"
    )


class VaeParams(EncoderParams):
    """Stage `vae`: the baseline encoder; its latent mean is the VAE embedding."""

    latent_dim: int = Field(32, ge=1, le=65536, description="latent size (the paper: 32)")
    # The paper gives no learning rate for its VAE; at the TDC's 1e-4 it learns far slower (README, Encoders).
    lr: float = Field(1e-3, ge=1e-7, le=1.0, description="Adam learning rate (the paper gives none for the VAE)")
    kl_warmup_epochs: int = Field(3, ge=0, le=10_000, description="KL weight 1/(n+1), 2/(n+1), ... to 1 over n epochs")
    agent_weight: float = Field(1.0, ge=1.0, le=1e6, description="agent cell's weight in training; 1 = plain ELBO")


class Params(Section):
    """The whole `params.yaml`."""

    checkpoint_every: int = Field(4, ge=1, description="frames of the expert video between two reward checkpoints")
    datasets: dict[str, DatasetParams] = Field({}, description="named demonstration datasets")
    demos: DemosParams = DemosParams()
    pairs: PairsParams = PairsParams()
    task: TaskParams = Field(TaskParams(), description="the maze-sequence task the agent plays")
    tdc: TdcParams = TdcParams()
    tdc_by_dataset: dict[str, dict[str, Any]] = Field(
        {}, description="per dataset: the tdc keys its TDC sets otherwise (its own budget); {} = none"
    )
    vae: VaeParams = VaeParams()
    analysis: AnalysisParams = AnalysisParams()
    agent: AgentParams = AgentParams()
    evaluate: EvaluateParams = EvaluateParams()

    @model_validator(mode="after")
    def _check(self):
        if not self.datasets:
            raise ValueError("datasets: at least one dataset is needed")
        for name in self.datasets:
            if not name.replace("_", "").replace("-", "").isalnum():
                raise ValueError(f"datasets.{name}: names may hold letters, digits, '_' and '-' only")
        if self.task.observe_state and self.agent.policy.goal_input == "none":
            raise ValueError(
                "task.observe_state = true and agent.policy.goal_input = 'none': the policy reads the state's "
                "embedding beside the goal's only"
            )
        unknown = [name for name in self.agent.datasets if name not in self.datasets]
        if unknown:
            raise ValueError(f"agent.datasets: {unknown} not in datasets; known: {sorted(self.datasets)}")
        if self.tdc_by_dataset:  # dvc.yaml's tdc@<dataset> depends on tdc_by_dataset.<dataset>: one per dataset
            if set(self.tdc_by_dataset) != set(self.datasets):
                raise ValueError(
                    f"tdc_by_dataset: needs one entry per dataset ({{}} for none); has {sorted(self.tdc_by_dataset)}, "
                    f"datasets are {sorted(self.datasets)}"
                )
            for name in self.tdc_by_dataset:
                self.tdc_for(name)  # each entry must make valid tdc params
        return self

    def dataset(self, name: str) -> DatasetParams:
        if name not in self.datasets:
            raise ParamsError(f"datasets.{name}: no such dataset; known: {sorted(self.datasets)}")
        return self.datasets[name]

    def tdc_for(self, name: str) -> TdcParams:
        """The tdc section as dataset `name`'s TDC trains: with its `tdc_by_dataset` entry applied."""
        self.dataset(name)
        return build(
            TdcParams, {**self.tdc.model_dump(), **self.tdc_by_dataset.get(name, {})}, f"tdc_by_dataset.{name}"
        )


def _section_at(loc: tuple, root: Any = None) -> Any:
    """The section model at `loc` below `root` (default: params.yaml's top), or None."""
    tp: Any = root or Params
    for part in loc:
        if isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            tp = tp.model_fields[part].annotation
        elif typing.get_origin(tp) is dict:
            tp = typing.get_args(tp)[1]
        else:
            return None
    return tp


def _messages(errors: list[dict], root: Any = None, prefix: tuple = ()) -> list[str]:
    """pydantic's errors as the project says them: the params key, the value, what is allowed (`root`:
    the section validated, found at key `prefix` of params.yaml)."""
    key = lambda loc: "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".") or "params"  # noqa: E731
    unknown: dict[tuple, list[str]] = {}
    out = []
    for e in errors:
        loc, kind = tuple(e["loc"]), e["type"]
        if kind == "extra_forbidden":
            unknown.setdefault(loc[:-1], []).append(str(loc[-1]))
        elif kind == "value_error":  # a `_check`: its message starts with a key of its section
            out.append(f"{key(loc)}.{e['ctx']['error']}" if loc else str(e["ctx"]["error"]))
        elif kind == "missing":
            out.append(f"{key(loc)}: missing (required)")
        else:
            msg = e["msg"].replace("Input should be", "must be").split(" or instance of ")[0]
            if kind == "float_type" and isinstance(e["input"], str):
                msg += " (YAML reads 1e-6 as text; write 1.0e-6)"
            out.append(f"{key(loc)} = {e['input']!r}: {msg}")
    for loc, keys in unknown.items():
        allowed = sorted(getattr(_section_at(loc[len(prefix) :], root), "model_fields", {}))
        out.insert(0, f"{key(loc)}: unknown key(s) {sorted(keys)}; allowed: {allowed}")
    return out


def build(section: type[Section], raw: Any, where: str = "") -> Any:
    """Validate `raw` (a YAML mapping) as `section`, found at key `where` of params.yaml; raises ParamsError."""
    prefix = tuple(where.split(".")) if where else ()
    if raw is None:
        raw = {}
    try:
        return section.model_validate(raw)
    except ValidationError as e:
        # Report keys as params.yaml spells them: the section's own errors, placed at `where`.
        errors = [{**x, "loc": prefix + tuple(x["loc"])} for x in e.errors()]
        raise ParamsError("; ".join(_messages(errors, section, prefix))) from None


def raw_param(raw: Any, key: str, default: Any = None) -> Any:
    """The value at dotted `key` (`agent.policy.goal_input`) of params as loaded, not validated (an older
    params.yaml the schema may refuse); `default` where a section or the key is absent."""
    node = raw
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return default
        node = node[part]
    return node


def parse_params(raw: Any) -> Params:
    """Validate an already-loaded mapping (as read from params.yaml)."""
    return build(Params, raw)


def read_params_file(path: str | Path = "params.yaml") -> Any:
    """The params file as YAML data, not yet validated (the probe sets its overrides in it first)."""
    path = Path(path)
    if not path.exists():
        raise ParamsError(f"{path}: parameters file not found")
    try:
        return yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ParamsError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
    except yaml.YAMLError as e:
        raise ParamsError(f"{path}: not valid YAML: {e}") from e


def load_params(path: str | Path = "params.yaml") -> Params:
    return parse_params(read_params_file(path))


def stage_parser(doc: str | None) -> argparse.ArgumentParser:
    """The command line every per-dataset stage takes: `python -m stages.<stage> <dataset> [--params F]`."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", help="a key of `datasets` in params.yaml")
    parser.add_argument("--params", default="params.yaml")
    return parser
