"""The encoder registry: every kind of encoder, and what the rest of the pipeline derives from it.

A kind's name is its params section (`params.<name>`), its dvc.yaml stage (`<name>@<dataset>`), its
file (`data/encoders/<dataset>/<name>.safetensors`), a representation of the analysis stage and,
where it `pays`, a reward of the agent stages (`task/rewards.REWARDS`); `label` names it in the
report. A third encoder (a contrastive one, say) is a network module, a params section, a dvc.yaml
stage entry and a line of `KINDS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import nn

from stages.encoders.networks import TDC, VAE, NetConfig


@dataclass(frozen=True)
class EncoderKind:
    name: str
    label: str  # the report's
    network: Callable[[NetConfig, bool], nn.Module]  # (config, fast) → the network
    pays: bool = True  # an agent can be rewarded at checkpoints of its embedding


#: The paper's method first, then its baseline (the order of the analysis, report tables after sparse).
KINDS = {k.name: k for k in (EncoderKind("tdc", "TDC (ours)", TDC), EncoderKind("vae", "VAE", VAE))}
#: The kinds an agent can be rewarded by.
PAYING = tuple(name for name, k in KINDS.items() if k.pays)


def build_network(cfg: NetConfig, fast: bool = True) -> nn.Module:
    """The network of `cfg.kind` (ValueError for a kind not in `KINDS`)."""
    if cfg.kind not in KINDS:
        raise ValueError(f"kind = {cfg.kind!r}: must be one of {list(KINDS)}")
    cfg.check()
    return KINDS[cfg.kind].network(cfg, fast)
