"""The encoder networks of the paper's §4.2: embedding trunk, TDC classifier, VAE.

Shapes (N frames, W = grid size, C = `channels`, d = output size):

    obs      uint8[N, W, W, 3]   minigrid encoding (object, colour, state), [x][y][channel]
    embed    float[N, W, W, 24]  one learned 8-d embedding per channel, stacked (the paper's "24 channels")
    conv ×3  conv3×3–BN–ReLU: 24→C/2, C/2→C (↓2), C→C (↓2); ↓ = max-pool or stride 2 (`downsample`)
    res ×3   residual blocks at C channels, W/4 × W/4
    fc       flatten → d (TDC: 256; VAE: 2·32 for the latent mean and log-variance)

The paper's text and its public code differ; this follows the text (see
`PAPER_CODE_DIFFERENCES`, which the stages copy into their reports).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

#: Values each observation channel can take: minigrid's 11 object types, 6 colours,
#: and the state channel, which holds a door's state (0 open, 1 closed, 2 locked)
#: or, on the agent's cell, its direction (0–3).
VOCAB = (11, 6, 4)
CHANNEL_NAMES = ("object", "colour", "state")
EMBED_DIM = 8  # per channel, the paper's text

PAPER_CODE_DIFFERENCES = [
    "3 residual blocks after the conv blocks (paper text); the public code had none",
    "embedding = one linear layer to 256 (paper text); the public code had FC->256->256, "
    "then mean-subtraction and L2 normalisation",
    "classifier = product -> Linear 256 -> ReLU -> Linear K (paper text); the public code added dropout 0.5",
    "batch 128 (paper text); the public code used 64",
    "state-channel embedding has 4 entries (door states and the agent's 4 directions); "
    "the public code's Embedding(2, 8) cannot hold directions 2-3",
]


@dataclass(frozen=True)
class NetConfig:
    """Everything needed to rebuild a network; saved inside every encoder file."""

    kind: str  # a key of encoders/kinds.KINDS
    grid_size: int
    channels: int = 64
    embedding_dim: int = 256  # TDC: the embedding; VAE: the latent
    downsample: str = "maxpool"  # or "stride"
    residual_blocks: int = 3
    classes: int = 5  # TDC only: time-difference buckets

    def check(self) -> None:
        if self.grid_size % 4:
            raise ValueError(f"grid_size = {self.grid_size}: two ↓2 steps need a multiple of 4")
        if self.downsample not in ("maxpool", "stride"):
            raise ValueError(f"downsample = {self.downsample!r}: must be 'maxpool' or 'stride'")
        if self.channels % 2 or self.channels < 2:
            raise ValueError(f"channels = {self.channels}: must be an even number ≥ 2")

    def to_dict(self) -> dict:
        return asdict(self)


class CellEmbedding(nn.Module):
    """Per-channel `nn.Embedding(vocab, 8)`, concatenated: uint8[N, W, W, 3] → [N, 24, W, W].

    `fast=True` computes the same map as a multi-hot vector times the block-diagonal
    matrix of the three tables: a dense matmul instead of three gathers, whose
    backward (a scatter-add) is slow on CPU. Both give the same
    numbers from the same weights; the output is channels-last in memory.
    """

    def __init__(self, fast: bool = True):
        super().__init__()
        self.tables = nn.ModuleList(nn.Embedding(v, EMBED_DIM) for v in VOCAB)
        self.fast = fast
        offsets = torch.tensor([0, VOCAB[0], VOCAB[0] + VOCAB[1]])
        self.register_buffer("offsets", offsets, persistent=False)

    @property
    def out_channels(self) -> int:
        return EMBED_DIM * len(VOCAB)

    def weight(self) -> torch.Tensor:
        """float[21, 24]: the three tables as one block-diagonal matrix."""
        return torch.block_diag(*(t.weight for t in self.tables))

    def multi_hot(self, obs: torch.Tensor) -> torch.Tensor:
        """float[N, 21, W, W] (channels-last memory): three ones per cell, one per channel's value."""
        x = obs.long()
        hot = self.offsets.new_zeros(*x.shape[:-1], sum(VOCAB), dtype=torch.float32)
        return hot.scatter_(-1, x + self.offsets, 1.0).permute(0, 3, 1, 2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.fast:
            return (self.multi_hot(obs).permute(0, 2, 3, 1) @ self.weight()).permute(0, 3, 1, 2)
        return torch.cat([t(obs.long()[..., i]) for i, t in enumerate(self.tables)], dim=-1).permute(0, 3, 1, 2)


#: Grids of at most this many cells are convolved as one dense matmul (see Conv3x3).
DENSE_MAX_CELLS = 16


class Conv3x3(nn.Conv2d):
    """3×3 convolution, padding 1, no bias (batch norm follows), stride 1 or 2.

    With `dense=True`, an input grid of ≤ `DENSE_MAX_CELLS` cells (the residual
    blocks' 2×2 and 4×4) is convolved as one matmul of the flattened
    channels-last input with the unrolled ("Toeplitz") weight matrix: oneDNN's
    direct convolution is slow on such tiny grids, above all backward, while a
    [N, H·W·C] × [H·W·C, H'·W'·C'] matmul runs on the bf16 units. Same weights,
    same function; only the kernel differs.
    """

    def __init__(self, cin: int, cout: int, stride: int = 1, dense: bool = False):
        super().__init__(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.dense = dense
        self._unroll: dict[tuple, torch.Tensor] = {}

    def unroll_selector(self, h: int, w: int, device) -> torch.Tensor:
        """float[H·W·H'·W', 9]: one-hot of the tap joining input cell i to output cell o (zeros: none)."""
        key = (h, w, str(device))
        if key not in self._unroll:
            s = self.stride[0]
            ho, wo = (h - 1) // s + 1, (w - 1) // s + 1
            iy, ix = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
            oy, ox = torch.meshgrid(torch.arange(ho), torch.arange(wo), indexing="ij")
            ky = iy.reshape(-1, 1) - (oy.reshape(1, -1) * s - 1)
            kx = ix.reshape(-1, 1) - (ox.reshape(1, -1) * s - 1)
            valid = (ky >= 0) & (ky < 3) & (kx >= 0) & (kx < 3)
            tap = torch.where(valid, ky * 3 + kx, 9).reshape(-1)
            self._unroll[key] = F.one_hot(tap, 10)[:, :9].float().to(device)
        return self._unroll[key]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, h, w = x.shape
        if not self.dense or h * w > DENSE_MAX_CELLS:
            return super().forward(x)
        s = self.stride[0]
        ho, wo, cout = (h - 1) // s + 1, (w - 1) // s + 1, self.out_channels
        taps = self.weight.permute(2, 3, 1, 0).reshape(9, c * cout)  # [ky·kx, C·C']
        # The unrolled matrix as a matmul too (not a gather): its backward is then a matmul,
        # not a slow scatter-add into the 9 taps.
        matrix = (self.unroll_selector(h, w, x.device) @ taps).view(h * w, ho * wo, c, cout)
        matrix = matrix.permute(0, 2, 1, 3).reshape(h * w * c, ho * wo * cout)
        y = x.permute(0, 2, 3, 1).reshape(n, h * w * c) @ matrix  # a view when x is channels-last
        return y.view(n, ho, wo, cout).permute(0, 3, 1, 2)


def conv_block(cin: int, cout: int, down: str | None, fast: bool = False) -> nn.Sequential:
    """conv3×3 – BN – ReLU, optionally halving the grid (max-pool or stride 2).

    `fast` max-pools before the ReLU: ReLU is non-decreasing, so it commutes with
    the max, and a max that is ≤ 0 gets no gradient either way; the same
    function and gradient, with the ReLU on a quarter of the cells. Neither
    module has parameters, so the weights' names do not change.
    """
    layers: list[nn.Module] = [
        Conv3x3(cin, cout, stride=2 if down == "stride" else 1, dense=fast),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]
    if down == "maxpool":
        layers.insert(2 if fast else 3, nn.MaxPool2d(2))
    return nn.Sequential(*layers)


class ResidualBlock(nn.Module):
    """x + BN(conv(ReLU(BN(conv(x))))), then ReLU: the ResNet basic block."""

    def __init__(self, c: int, dense: bool = False):
        super().__init__()
        self.conv1 = Conv3x3(c, c, dense=dense)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = Conv3x3(c, c, dense=dense)
        self.bn2 = nn.BatchNorm2d(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        return F.relu(x + self.bn2(self.conv2(y)), inplace=True)


class Trunk(nn.Module):
    """The paper's embedding network: observations → a flat feature vector of size `out`."""

    def __init__(self, cfg: NetConfig, out: int, fast: bool = True):
        super().__init__()
        c = cfg.channels
        self.embed = CellEmbedding(fast)
        self.convs = nn.Sequential(
            conv_block(self.embed.out_channels, c // 2, None, fast),
            conv_block(c // 2, c, cfg.downsample, fast),
            conv_block(c, c, cfg.downsample, fast),
            *(ResidualBlock(c, fast) for _ in range(cfg.residual_blocks)),
        )
        self.fc = nn.Linear(c * (cfg.grid_size // 4) ** 2, out)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.embed.fast:
            return self.fc(self.convs(self.embed(obs)).flatten(1))
        # Embedding then the first conv are two linear maps: one conv of the multi-hot cells
        # with the composed weight is the same function of the same parameters (zero padding
        # included: an all-zero multi-hot embeds to zero), and it needs no input gradient,
        # since the multi-hot is data: the largest-grid backward of the trunk is skipped.
        first = self.convs[0][0]
        weight = torch.einsum("ocyx,vc->ovyx", first.weight, self.embed.weight())  # [C/2, 21, 3, 3]
        h = F.conv2d(self.embed.multi_hot(obs), weight, first.bias, padding=1, stride=first.stride)
        h = self.convs[0][1:](h)  # its batch norm and ReLU
        return self.fc(self.convs[1:](h).flatten(1))


class TDC(nn.Module):
    """Temporal-distance classifier: φ(a) ⊙ φ(b) → Linear 256 → ReLU → Linear K."""

    def __init__(self, cfg: NetConfig, fast: bool = True):
        super().__init__()
        self.cfg = cfg
        self.phi = Trunk(cfg, cfg.embedding_dim, fast)
        self.head = nn.Sequential(nn.Linear(cfg.embedding_dim, 256), nn.ReLU(inplace=True), nn.Linear(256, cfg.classes))

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        return self.phi(obs)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        # One trunk pass over both frames: twice the batch, half the calls.
        za, zb = self.phi(torch.cat([a, b])).chunk(2)
        return self.head(za * zb)


class VAE(nn.Module):
    """Variational autoencoder over single frames; the latent mean is its embedding.

    Encoder: the trunk, to 2·d (latent mean and log-variance). Decoder: Linear →
    C/2 × W × W, two conv–BN–ReLU blocks at full resolution, and a 1×1 conv to
    logits for every cell and channel (11 + 6 + 4 classes), so reconstruction is
    a categorical cross-entropy per cell and channel.

    Why not a mirror of the trunk (upsampling from W/4): nearest-upsampled
    features are constant over 4×4 blocks, and such a decoder never learned to
    place the one-cell agent, goal or doors, not even as a plain autoencoder
    (README, Encoders). The paper does not describe its decoder.
    """

    def __init__(self, cfg: NetConfig, fast: bool = True):
        super().__init__()
        self.cfg = cfg
        self.hidden = cfg.channels // 2
        self.encoder = Trunk(cfg, 2 * cfg.embedding_dim, fast)
        self.fc = nn.Linear(cfg.embedding_dim, self.hidden * cfg.grid_size**2)
        self.decoder = nn.Sequential(
            conv_block(self.hidden, self.hidden, None, fast),
            conv_block(self.hidden, self.hidden, None, fast),
            nn.Conv2d(self.hidden, sum(VOCAB), 1),
        )

    def posterior(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_var = self.encoder(obs).chunk(2, dim=1)
        return mean, log_var

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        return self.posterior(obs)[0]

    def decode(self, z: torch.Tensor) -> list[torch.Tensor]:
        """Latents [N, d] → per-channel logits, [N, vocab_c, W, W] for each channel c."""
        w = self.cfg.grid_size
        h = self.fc(z).view(len(z), w, w, self.hidden).permute(0, 3, 1, 2)  # channels-last, like the trunk
        return list(self.decoder(h).split(VOCAB, dim=1))

    def forward(self, obs: torch.Tensor, generator: torch.Generator | None = None):
        mean, log_var = self.posterior(obs)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        z = mean + noise * (0.5 * log_var).exp()
        return self.decode(z), mean, log_var


def vae_loss(
    logits: list[torch.Tensor], obs: torch.Tensor, mean: torch.Tensor, log_var: torch.Tensor,
    cell_weight: torch.Tensor | None = None,
):  # fmt: skip
    """Negative ELBO per frame (nats), its reconstruction part and its KL.

    Reconstruction: cross-entropy summed over the W·W cells and 3 channels (each cell's terms
    times `cell_weight[N, W, W]` when given: then not the ELBO); KL(q(z|x) ‖ N(0, I)) summed
    over latent dimensions; both averaged over frames.
    """
    target = obs.long()
    if cell_weight is None:
        recon = sum(F.cross_entropy(lg.float(), target[..., i], reduction="sum") for i, lg in enumerate(logits))
    else:
        recon = sum((F.cross_entropy(lg.float(), target[..., i], reduction="none") * cell_weight).sum()
                    for i, lg in enumerate(logits))  # fmt: skip
    recon = recon / len(obs)
    mean, log_var = mean.float(), log_var.float()
    kl = 0.5 * (mean.pow(2) + log_var.exp() - 1 - log_var).sum(1).mean()
    return recon + kl, recon, kl
