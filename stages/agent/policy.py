"""The agent's features extractor: the maze grid through a small conv net, the goal embedding through a
linear layer, concatenated (SB3 `MultiInputPolicy`, `features_extractor_class=GridGoalExtractor`).

Shapes (B observations, W = grid size, P = `patch`, C1, C2 = `channels`, d = embedding size):

    grid     float[B, 3, W, W]    minigrid's (object, colour, state) codes; SB3's `VecTransposeImage`
                                  puts the channels first, `normalize_images=False` keeps the codes
    one-hot  float[B, 21, W, W]   11 objects + 6 colours + 4 states
    conv     P×P stride P → C1, ReLU; 3×3 stride 2 → C2, ReLU   (W/P, then W/(2P) a side)
    fc       flatten → `hidden`, ReLU
    goal     float[B, d] → Linear → `goal_features`, ReLU       (the next checkpoint's φ; absent for sparse)
    out      concat: hidden + goal_features

Why this shape: the one-hot code fed to a convolution is the same linear map as a per-channel
`nn.Embedding`, but its backward pass is far cheaper on a CPU (DESIGN.md §7: ~6 100 against
~3 700 PPO steps/s). A first convolution of stride P = 2 (a P×P patch, so no cell is skipped)
runs the rest of the net on a quarter of the cells: on 16×16 the network's cost decides PPO's speed.
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from stages.encoders.networks import VOCAB

#: Where each observation channel's codes start in the one-hot planes: objects 0-10, colours 11-16, states 17-20.
OFFSETS = (0, VOCAB[0], VOCAB[0] + VOCAB[1])
ONE_HOT = sum(VOCAB)


class GridGoalExtractor(BaseFeaturesExtractor):
    """Dict(grid, [goal]) → float[B, hidden (+ goal_features)]."""

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        channels: tuple[int, int] = (32, 64),
        patch: int = 2,
        hidden: int = 256,
        goal_features: int = 64,
    ):
        grid = observation_space["grid"]
        if len(grid.shape) != 3 or grid.shape[0] != 3 or grid.shape[1] != grid.shape[2]:
            raise ValueError(f"grid observations must be channel-first [3, W, W] (VecTransposeImage), got {grid.shape}")
        size = grid.shape[1]
        if size % (2 * patch):
            raise ValueError(f"grid side {size} must be a multiple of 2 × patch = {2 * patch}")
        has_goal = "goal" in observation_space.spaces
        super().__init__(observation_space, hidden + (goal_features if has_goal else 0))
        c1, c2 = channels
        side = size // (2 * patch)
        self.grid_net = nn.Sequential(
            nn.Conv2d(ONE_HOT, c1, patch, stride=patch),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(c2 * side * side, hidden),
            nn.ReLU(),
        )
        self.goal_net = None
        if has_goal:
            self.goal_net = nn.Sequential(nn.Linear(observation_space["goal"].shape[0], goal_features), nn.ReLU())
        self.register_buffer("offsets", torch.tensor(OFFSETS).view(1, 3, 1, 1), persistent=False)

    def one_hot(self, grid: torch.Tensor) -> torch.Tensor:
        """float[B, 3, W, W] codes → float[B, 21, W, W] one-hot planes."""
        codes = grid.long() + self.offsets
        out = torch.zeros(grid.shape[0], ONE_HOT, *grid.shape[2:], device=grid.device)
        return out.scatter_(1, codes, 1.0)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        features = self.grid_net(self.one_hot(obs["grid"]))
        if self.goal_net is None:
            return features
        return torch.cat([features, self.goal_net(obs["goal"])], dim=1)
