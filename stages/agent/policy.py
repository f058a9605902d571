"""The agent's features extractor: the maze grid through a small net, the goal embedding through a
linear layer, concatenated (SB3 `MultiInputPolicy`, `features_extractor_class=GridGoalExtractor`).

Shapes (B observations, W = grid size, C1, C2 = `channels`, d = embedding size):

    grid     float[B, 3, W, W]      minigrid's (object, colour, state) codes; SB3's `VecTransposeImage`
                                    puts the channels first, `normalize_images=False` keeps the codes
    one-hot  21 planes per cell     11 objects + 6 colours + 4 states
    net "patch" (default):
      2×2 patches → Linear → C1, ReLU        [B, W/2, W/2, C1]
      2×2 patches → Linear → C2, ReLU        [B, W/4, W/4, C2]
      flatten → Linear → hidden, ReLU
    net "conv" (the larger reference):
      conv 3×3 → C1, ReLU; conv 3×3 stride 2 → C2, ReLU; conv 3×3 stride 2 → C2, ReLU (full resolution first)
      flatten → Linear → hidden, ReLU
    goal     float[B, d] → Linear → goal_features, ReLU   (the next checkpoint's φ; absent for sparse)
    out      concat: hidden + goal_features

Why "patch": the one-hot code fed to a linear map is the same as a per-channel `nn.Embedding`, but
its backward pass is far cheaper on a CPU (no scatter-add); and a 2×2 stride-2 convolution is a
linear map of each 2×2 patch, which as a plain matrix product on channels-last tensors costs a
fraction of a convolution call at these sizes (oneDNN's small convolutions, forward and backward,
were most of PPO's update). No cell is skipped: every cell is in exactly one patch. With `bf16` the
extractor runs under bf16 autocast (its output cast back to fp32), in rollouts and updates alike.
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from stages.encoders.networks import VOCAB

#: Where each observation channel's codes start in a cell's one-hot planes: objects 0-10, colours 11-16, states 17-20.
OFFSETS = (0, VOCAB[0], VOCAB[0] + VOCAB[1])
ONE_HOT = sum(VOCAB)
NETS = ("patch", "conv")


def patches(x: torch.Tensor) -> torch.Tensor:
    """[B, H, W, C] → [B, H/2, W/2, 4·C]: each 2×2 patch's cells side by side."""
    b, h, w, c = x.shape
    return x.view(b, h // 2, 2, w // 2, 2, c).transpose(2, 3).reshape(b, h // 2, w // 2, 4 * c)


class GridGoalExtractor(BaseFeaturesExtractor):
    """Dict(grid, [goal]) → float[B, hidden (+ goal_features)]."""

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        net: str = "patch",
        channels: tuple[int, int] = (32, 64),
        hidden: int = 128,
        goal_features: int = 64,
        bf16: bool = False,
    ):
        grid = observation_space["grid"]
        if len(grid.shape) != 3 or grid.shape[0] != 3 or grid.shape[1] != grid.shape[2]:
            raise ValueError(f"grid observations must be channel-first [3, W, W] (VecTransposeImage), got {grid.shape}")
        if net not in NETS:
            raise ValueError(f"net = {net!r}: must be one of {list(NETS)}")
        size = grid.shape[1]
        if size % 4:
            raise ValueError(f"grid side {size}: two halvings need a multiple of 4")
        has_goal = "goal" in observation_space.spaces
        super().__init__(observation_space, hidden + (goal_features if has_goal else 0))
        (c1, c2), side = channels, size // 4
        self.net = net
        # bf16 autocast of the extractor (outputs back to fp32 for SB3's heads), in rollouts and updates
        # alike, so that PPO's first-epoch probability ratio is 1.
        self.dtype = torch.bfloat16 if bf16 else torch.float32
        if net == "patch":
            self.cells = nn.Sequential(nn.Linear(4 * ONE_HOT, c1), nn.ReLU())
            self.quads = nn.Sequential(nn.Linear(4 * c1, c2), nn.ReLU())
            # A patch's 12 codes (4 cells × 3 channels, in `patches` order) index its 4·21 one-hot planes.
            cell = torch.arange(4).repeat_interleave(3) * ONE_HOT
            self.register_buffer("patch_offsets", cell + torch.tensor(OFFSETS).repeat(4), persistent=False)
        else:
            self.convs = nn.Sequential(
                nn.Conv2d(ONE_HOT, c1, 3, padding=1), nn.ReLU(),
                nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(),
                nn.Conv2d(c2, c2, 3, stride=2, padding=1), nn.ReLU(),
            )  # fmt: skip
            self.register_buffer("offsets", torch.tensor(OFFSETS).view(1, 3, 1, 1), persistent=False)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(c2 * side * side, hidden), nn.ReLU())
        self.goal_net = None
        if has_goal:
            self.goal_net = nn.Sequential(nn.Linear(observation_space["goal"].shape[0], goal_features), nn.ReLU())

    def grid_features(self, grid: torch.Tensor) -> torch.Tensor:
        codes = grid.long()
        b, _, w, _ = codes.shape
        if self.net == "conv":
            one_hot = torch.zeros(b, ONE_HOT, w, w, device=grid.device, dtype=self.dtype)
            return self.convs(one_hot.scatter_(1, codes + self.offsets, 1.0))
        # The codes (small) go to patch order first, so the one-hot is built where the matmul reads it.
        codes = patches(codes.permute(0, 2, 3, 1)) + self.patch_offsets  # [B, W/2, W/2, 12]
        one_hot = torch.zeros(b, w // 2, w // 2, 4 * ONE_HOT, device=grid.device, dtype=self.dtype)
        one_hot.scatter_(3, codes, 1.0)
        return self.quads(patches(self.cells(one_hot)))

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        with torch.autocast(obs["grid"].device.type, dtype=torch.bfloat16, enabled=self.dtype == torch.bfloat16):
            return self._features(obs).float()

    def _features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        features = self.fc(self.grid_features(obs["grid"]))
        if self.goal_net is None:
            return features
        return torch.cat([features, self.goal_net(obs["goal"])], dim=1)
