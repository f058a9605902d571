"""Encoder files (`data/encoders/<dataset>/{tdc,vae}.safetensors`) and the one way to embed with them.

An encoder file is a safetensors file: the weights (fp32), and as its string metadata

    format        "tdc-maze-encoder"
    version       "2"
    config        networks.NetConfig as JSON: enough to rebuild the network
    info          free-form provenance as JSON: dataset, params, best epoch, ...

Loading runs no pickled code, and the same weights give the same bytes (so DVC sees an unchanged
output when a retrain reproduces them).

Analyses, the agent and outside users embed observations with `embed`:

    from stages.encoders import embed, load_encoder
    phi = load_encoder("data/encoders/maze16_10k/tdc.safetensors")
    z = embed(phi, frames.obs)        # uint8[N, W, W, 3] -> float32[N, d]
    z = phi(frames.obs)               # the same (an Encoder is a callable)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from stages.atomic import atomic_path
from stages.encoders.kinds import build_network
from stages.encoders.networks import CHANNEL_NAMES, VOCAB, Conv3x3, NetConfig
from stages.errors import InputError
from stages.runtime import resolve_device

FORMAT, VERSION = "tdc-maze-encoder", 2


class EncoderFileError(InputError, ValueError):
    """An encoder file is missing, unreadable, or does not fit the observations."""


def save_encoder(path: str | Path, model: torch.nn.Module, cfg: NetConfig, info: dict) -> None:
    from safetensors.torch import save

    state = {k: v.detach().cpu().float() if v.is_floating_point() else v.cpu() for k, v in model.state_dict().items()}
    state = {k: v.contiguous() for k, v in sorted(state.items())}
    dumps = lambda obj: json.dumps(obj, sort_keys=True, separators=(",", ":"))  # noqa: E731
    metadata = {"format": FORMAT, "version": str(VERSION), "config": dumps(cfg.to_dict()), "info": dumps(info)}
    with atomic_path(path) as tmp:
        tmp.write_bytes(_sorted_header(save(state, metadata=metadata)))


def _sorted_header(raw: bytes) -> bytes:
    """A safetensors file with its JSON header's keys sorted: the library writes the metadata in hash
    order, which changes from process to process. Offsets count from the data, so they stay right."""
    n = int.from_bytes(raw[:8], "little")
    header = json.dumps(json.loads(raw[8 : 8 + n]), sort_keys=True, separators=(",", ":")).encode()
    header += b" " * (-len(header) % 8)  # the format aligns the data to 8 bytes
    return len(header).to_bytes(8, "little") + header + raw[8 + n :]


@dataclass
class Encoder:
    """A loaded encoder: the network, made for inference (`for_inference`), and where it came from.
    Call it to embed. To train further, rebuild the network from the file's config and weights."""

    path: Path
    config: NetConfig
    network: torch.nn.Module
    device: torch.device
    info: dict

    @property
    def dim(self) -> int:
        return self.config.embedding_dim

    @property
    def grid_size(self) -> int:
        return self.config.grid_size

    def __call__(self, obs: np.ndarray, batch_size: int = 4096) -> np.ndarray:
        return embed(self, obs, batch_size)


def load_encoder(
    path: str | Path, device: str = "auto", kind: str | None = None, grid_size: int | None = None
) -> Encoder:
    """Read an encoder file and rebuild its network (eval mode, on `device`); with `kind` (tdc, vae) or
    `grid_size`, EncoderFileError unless the file is that encoder."""
    path = Path(path)
    if not path.exists():
        raise EncoderFileError(f"{path}: no encoder file (run the tdc or vae stage first)")
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            metadata = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open is not a dict)
    except Exception as e:  # truncated file, random bytes, another format, ...
        raise EncoderFileError(f"{path}: not a readable encoder file ({type(e).__name__}: {e})") from e
    if metadata.get("format") != FORMAT:
        raise EncoderFileError(f"{path}: not an encoder file (no format '{FORMAT}')")
    if metadata.get("version") != str(VERSION):
        raise EncoderFileError(f"{path}: encoder file version {metadata.get('version')}, this code reads {VERSION}")
    try:
        cfg = NetConfig(**json.loads(metadata["config"]))
        # The file's weights replace the initial ones, whose draws must not move the caller's random
        # stream: an agent loads its encoder again, for the held-out plays, after PPO is seeded.
        with torch.random.fork_rng(devices=[]):
            network = build_network(cfg)
        network.load_state_dict(state)  # strict: every weight present, every shape right
        info = json.loads(metadata.get("info", "{}"))
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise EncoderFileError(f"{path}: encoder file does not rebuild its network ({e})") from e
    if kind is not None and cfg.kind != kind:
        raise EncoderFileError(f"{path}: a {cfg.kind} encoder, expected the {kind} encoder")
    if grid_size is not None and cfg.grid_size != grid_size:
        w = cfg.grid_size
        raise EncoderFileError(f"{path}: encoder for {w}x{w} grids, the dataset's mazes are {grid_size}x{grid_size}")
    dev = resolve_device(device)
    return Encoder(path, cfg, for_inference(network, dev), dev, info)


def for_inference(network: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """The network as `embed` runs it: in eval mode, on `device`, the same function up to float
    rounding, computed faster.

    - Direct convolutions: the unrolled-matmul ones (`networks.Conv3x3(dense=True)`)
      pay off in training's backward; without one, oneDNN's direct kernel is faster
      at every batch size, as the unrolled matrix is rebuilt on each call.
    - Each batch norm folded into the convolution before it (in eval mode it is
      an affine map per channel).
    - Convolution weights channels-last, the layout of the trunk's activations
      (the same numbers). README, Speed, has what each saves.
    """
    network.eval()
    for module in network.modules():
        if isinstance(module, Conv3x3):
            module.dense = False
        children = list(module.named_children())
        for (_, conv), (name, norm) in zip(children, children[1:]):
            if isinstance(conv, Conv3x3) and isinstance(norm, torch.nn.BatchNorm2d):
                _fold_batch_norm(conv, norm)
                setattr(module, name, torch.nn.Identity())
    return network.to(device, memory_format=torch.channels_last)


@torch.no_grad()
def _fold_batch_norm(conv: Conv3x3, norm: torch.nn.BatchNorm2d) -> None:
    """conv ← norm ∘ conv: eval-mode batch norm is y·γ/√(var + ε) + (β − mean·γ/√(var + ε)) per channel."""
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
    shift = norm.bias - norm.running_mean * scale
    if conv.bias is not None:
        shift = shift + conv.bias * scale
    conv.weight.mul_(scale.view(-1, 1, 1, 1))
    conv.bias = torch.nn.Parameter(shift)


def check_observations(obs: np.ndarray, grid_size: int, where: str) -> np.ndarray:
    """uint8[N, W, W, 3] with every channel value in range, or EncoderFileError naming `where`."""
    obs = np.asarray(obs)
    if obs.ndim != 4 or obs.shape[1:] != (grid_size, grid_size, 3):
        raise EncoderFileError(
            f"{where}: encoder for {grid_size}x{grid_size} grids (uint8[N, {grid_size}, {grid_size}, 3]); "
            f"got observations of shape {obs.shape}"
        )
    if obs.dtype != np.uint8:
        raise EncoderFileError(f"{where}: observations must be uint8, got {obs.dtype}")
    for c, (name, vocab) in enumerate(zip(CHANNEL_NAMES, VOCAB)):
        if len(obs) and obs[..., c].max() >= vocab:
            raise EncoderFileError(f"{where}: {name} channel value {obs[..., c].max()} outside 0..{vocab - 1}")
    return obs


def embed(encoder: Encoder | str | Path, obs: np.ndarray, batch_size: int = 4096) -> np.ndarray:
    """Embed observations: uint8[N, W, W, 3] → float32[N, d].

    `encoder` is an `Encoder` or the path of an encoder file. Runs in eval mode
    (batch norm uses its running statistics, so each frame's embedding does not
    depend on the others), in fp32, without gradients, `batch_size` frames per
    call. TDC: d = 256, the trunk φ; VAE: d = 32, the posterior mean.
    """
    if not isinstance(encoder, Encoder):
        encoder = load_encoder(encoder)
    obs = check_observations(obs, encoder.grid_size, str(encoder.path))
    net = encoder.network.eval()
    out = np.empty((len(obs), encoder.dim), dtype=np.float32)
    with torch.inference_mode():
        for s in range(0, len(obs), batch_size):
            x = torch.tensor(obs[s : s + batch_size], device=encoder.device)
            out[s : s + len(x)] = net.embed(x).float().cpu().numpy()
    return out
