"""The agent's features extractor: the maze grid through a small net, the goal embedding joined to it
(SB3 `MultiInputPolicy`, `features_extractor_class=GridGoalExtractor`).

Shapes (B observations, W = grid size, d = embedding size):

    grid     float[B, 3, W, W]      minigrid's (object, colour, state) codes; SB3's `VecTransposeImage`
                                    puts the channels first, `normalize_images=False` keeps the codes
    one-hot  21 planes per cell     11 objects + 6 colours + 4 states
    net "patch" (default, channels C1, C2):
      2×2 patches → Linear → C1, ReLU; 2×2 patches → Linear → C2, ReLU; flatten → Linear → hidden, ReLU
    net "conv" (C1, C2): conv 3×3 → C1; conv 3×3 stride 2 → C2; conv 3×3 stride 2 → C2 (ReLU each)
    net "paper" (the paper's PPO code, C1, C2, C3 = 64, 128, 256, hidden 512): three conv 3×3 stride 2,
      flatten → Linear → hidden; its per-channel embedding to 8 is a linear map of the one-hot code,
      folded into the first conv's weights (the same functions)
    goal     float[B, d], the next checkpoint's φ (absent for sparse); goal_norm "unit": mean-centred and
             L2-normalised first, as the paper's embedding network outputs φ
    state    float[B, d], the agent's own φ(s) (`task.observe_state`), normed as the goal and joined to
             it: [goal, state] takes the goal's place below
    action   float[B, A], the policy's previous action one-hot (`task.observe_action`): joined to the
             extractor's output as it is, so that the heads can keep a turn going (left after right
             undoes it; a memoryless argmax policy can swing between two poses for ever)
    goal_frame float[B, 3, W, W], the next checkpoint's frame of the video (`task.goal_frame`): its codes
             one-hot beside the grid's, 42 planes per cell, so that the grid net's first layer sees in
             each cell both where the agent is and where the video has it next
    view "egocentric": the grid (and goal frame) as the agent sees it before the net: turned so that it
             faces up the rows, its cell fixed at (W−3, W−3), 2W−4 cells a side so that every cell of the
             maze's inside stays in view, cells off the grid coded 0 (minigrid's "unseen"); its own cell keeps
             its compass direction. Forward, left and right then mean the same wherever the agent stands,
             which helps agents generalise across layouts (Hill et al. 2020, "Environmental drivers of
             systematic generalization in situated agents")
    goal_input "concat": out = [grid features, ReLU(Linear(goal) → goal_features)]
    goal_input "gru" (the paper's "hidden state set to the next checkpoint embedding"):
             out = GRUCell(input = grid features, state = Linear(goal) → hidden): the goal gates the
             grid features multiplicatively. The state is set from the goal at every step, so nothing
             recurs and PPO needs no recurrent buffer; the projection gives VAE (d = 32) and TDC (d = 256)
             agents the same width.
    goal_input "none": out = grid features; the goal is not an input (a control: the checkpoint reward
             alone, so that what the goal embedding adds shows against it). Under the paper's τ both
             encoders pay the same states, so unshaped TDC and VAE agents of one seed are then one run.

Why one-hot and matrix products: a one-hot code fed to a linear map is the same as `nn.Embedding`, but
its backward pass is far cheaper on a CPU (no scatter-add); a stride-2 convolution is a linear map of
each window, which as one matrix product on channels-last tensors costs a fraction of oneDNN's small
convolutions (most of PPO's update). With `bf16` the extractor runs under bf16 autocast (its output
cast back to fp32), in rollouts and updates alike.

`FlooredPolicy` is SB3's policy whose action distribution is (1 − ε)·softmax + ε/A (`policy.action_floor`
ε, A actions): every action keeps at least ε/A, so a state the agent stands on for a whole time limit
still tries each action. Sampling, log-probabilities and entropy all use that mixture (PPO stays on its
own policy); the most likely action is the softmax's. ε = 0 is SB3's policy, unchanged.
"""

from __future__ import annotations

import gymnasium
import torch
import torch.nn.functional as F
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.distributions import Categorical

from stages.encoders.networks import VOCAB
from stages.world.maze import DIR_TO_VEC, OBJ_AGENT

#: Where each observation channel's codes start in a cell's one-hot planes: objects 0-10, colours 11-16, states 17-20.
OFFSETS = (0, VOCAB[0], VOCAB[0] + VOCAB[1])
ONE_HOT = sum(VOCAB)
NETS = ("patch", "conv", "paper")
GOAL_INPUTS = ("concat", "gru", "none")
GOAL_NORMS = ("none", "unit")
VIEWS = ("grid", "egocentric")
#: Each net's widths and hidden size where params leave them unset (None).
NET_DEFAULTS = {"patch": ((32, 64), 128), "conv": ((32, 64), 128), "paper": ((64, 128, 256), 512)}


def patches(x: torch.Tensor) -> torch.Tensor:
    """[B, H, W, C] → [B, H/2, W/2, 4·C]: each 2×2 patch's cells side by side."""
    b, h, w, c = x.shape
    return x.view(b, h // 2, 2, w // 2, 2, c).transpose(2, 3).reshape(b, h // 2, w // 2, 4 * c)


def windows3x3(x: torch.Tensor) -> torch.Tensor:
    """[B, H, W, C] → [B, ⌈H/2⌉, ⌈W/2⌉, 9·C]: the 3×3 windows of a stride-2 convolution with zero padding 1,
    each window's cells side by side (im2col on channels-last tensors)."""
    x = F.pad(x, (0, 0, 1, 1, 1, 1))
    b, h, w, c = x.shape
    rows, cols = (h - 1) // 2, (w - 1) // 2
    s = x.stride()
    win = x.as_strided((b, rows, cols, 3, 3, c), (s[0], 2 * s[1], 2 * s[2], s[1], s[2], s[3]))
    return win.reshape(b, rows, cols, 9 * c)


def view_side(size: int, view: str) -> int:
    """The side of the grid net's input: the grid's, or 2W − 4 for the egocentric view (`egocentric`)."""
    return 2 * size - 4 if view == "egocentric" else size


def egocentric_offsets(size: int) -> torch.Tensor:
    """int64[4, S, S]: per compass direction d, where each cell (row, col) of the egocentric view lies
    relative to the agent's cell, S = 2W − 4 (row W − 3 − k is k cells ahead, col W − 3 + k k cells right),
    as an offset into the grid padded by W − 2 cells each side (`egocentric`), so that none falls off it."""
    side, centre, padded = view_side(size, "egocentric"), size - 3, 3 * size - 4
    ahead = centre - torch.arange(side).view(side, 1)  # [S, 1]
    right = torch.arange(side).view(1, side) - centre  # [1, S]
    vec = torch.from_numpy(DIR_TO_VEC)
    out = torch.empty(4, side, side, dtype=torch.int64)
    for d in range(4):
        forward, rightward = vec[d], vec[(d + 1) % 4]  # a right turn is d + 1
        dx, dy = ahead * forward[0] + right * rightward[0], ahead * forward[1] + right * rightward[1]
        out[d] = dx * padded + dy
    return out


def egocentric(codes: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """int[B, W, W, C] codes indexed (x, y), the grid's own three channels first → int[B, S, S, C]: the
    agent-centred view (`egocentric_offsets`), cells off the grid 0; the agent's pose is read from the first
    three channels, so frames stacked behind them (the goal frame) are seen from where the agent stands now."""
    b, w, _, c = codes.shape
    pad, padded = w - 2, 3 * w - 4
    cell = (codes[..., 0].reshape(b, w * w) == OBJ_AGENT).int().argmax(1)
    x, y = torch.div(cell, w, rounding_mode="floor"), cell % w
    direction = codes[torch.arange(b), x, y, 2]
    rows = F.pad(codes, (0, 0, pad, pad, pad, pad)).reshape(b * padded * padded, c)
    agent = torch.arange(b) * padded * padded + (x + pad) * padded + (y + pad)
    index = agent.view(b, 1, 1) + offsets[direction]  # one row per view cell: a single gather
    return rows.index_select(0, index.view(-1)).view(*index.shape, c)


def cell_planes(dtype: torch.dtype) -> torch.Tensor:
    """float[11·6·4, 21]: the one-hot planes of each (object, colour, state), row (o·6 + c)·4 + s."""
    codes = torch.cartesian_prod(*(torch.arange(v) for v in VOCAB))  # the last code varies fastest
    return torch.zeros(len(codes), ONE_HOT, dtype=dtype).scatter_(1, codes + torch.tensor(OFFSETS), 1.0)


def unit_goal(goal: torch.Tensor) -> torch.Tensor:
    """Mean-centred, L2-normalised rows (an all-zero goal, after the last checkpoint, stays zero)."""
    g = goal - goal.mean(dim=1, keepdim=True)
    return g / g.norm(dim=1, keepdim=True).clamp_min(1e-8)


class GridGoalExtractor(BaseFeaturesExtractor):
    """Dict(grid, [goal]) → float[B, features_dim]."""

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        net: str = "patch",
        channels: tuple[int, ...] | None = None,
        hidden: int | None = None,
        goal_features: int = 64,
        goal_input: str = "concat",
        goal_norm: str = "none",
        view: str = "grid",
        bf16: bool = False,
    ):
        grid = observation_space["grid"]
        if len(grid.shape) != 3 or grid.shape[0] != 3 or grid.shape[1] != grid.shape[2]:
            raise ValueError(f"grid observations must be channel-first [3, W, W] (VecTransposeImage), got {grid.shape}")
        for name, value, allowed in (("net", net, NETS), ("goal_input", goal_input, GOAL_INPUTS),
                                     ("goal_norm", goal_norm, GOAL_NORMS), ("view", view, VIEWS)):  # fmt: skip
            if value not in allowed:
                raise ValueError(f"{name} = {value!r}: must be one of {list(allowed)}")
        channels = tuple(channels or NET_DEFAULTS[net][0])
        hidden = hidden or NET_DEFAULTS[net][1]
        if len(channels) != (3 if net == "paper" else 2):
            raise ValueError(f"channels = {list(channels)}: net {net!r} takes {3 if net == 'paper' else 2} widths")
        size = view_side(grid.shape[1], view)
        if size % 4:
            raise ValueError(f"grid side {size} (view {view!r}): two halvings need a multiple of 4")
        has_goal = "goal" in observation_space.spaces and goal_input != "none"
        if goal_input == "none" and "state" in observation_space.spaces:
            raise ValueError("goal_input 'none' with a state embedding: the state is read beside the goal only")
        #: Frames one-hot side by side in each cell: the grid, and the goal frame where observed.
        self.frames = ("grid", "goal_frame") if "goal_frame" in observation_space.spaces else ("grid",)
        planes = ONE_HOT * len(self.frames)
        #: the previous action's width (`task.observe_action`), 0 where not observed
        self.actions = observation_space["action"].shape[0] if "action" in observation_space.spaces else 0
        features = hidden + (goal_features if has_goal and goal_input == "concat" else 0) + self.actions
        super().__init__(observation_space, features)
        self.net, self.goal_input, self.goal_norm = net, goal_input, goal_norm
        # bf16 autocast of the extractor (outputs back to fp32 for SB3's heads), in rollouts and updates
        # alike, so that PPO's first-epoch probability ratio is 1.
        self.dtype = torch.bfloat16 if bf16 else torch.float32
        self.register_buffer("cell_planes", cell_planes(self.dtype), persistent=False)
        ego = egocentric_offsets(grid.shape[1]) if view == "egocentric" else None
        self.register_buffer("view", ego, persistent=False)  # None: the grid as it is
        if net == "patch":
            c1, c2 = channels
            self.cells = nn.Sequential(nn.Linear(4 * planes, c1), nn.ReLU())
            self.quads = nn.Sequential(nn.Linear(4 * c1, c2), nn.ReLU())
            flat = c2 * (size // 4) ** 2
        elif net == "conv":
            c1, c2 = channels
            self.convs = nn.Sequential(
                nn.Conv2d(planes, c1, 3, padding=1), nn.ReLU(),
                nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(),
                nn.Conv2d(c2, c2, 3, stride=2, padding=1), nn.ReLU(),
            )  # fmt: skip
            flat = c2 * (size // 4) ** 2
        else:
            widths, side = (planes, *channels), size
            self.strided = nn.ModuleList(nn.Linear(9 * a, b) for a, b in zip(widths, widths[1:]))
            for _ in channels:
                side = (side + 1) // 2
            flat = channels[-1] * side * side
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(flat, hidden), nn.ReLU())
        self.goal_net = self.gru = None
        if has_goal:
            d = observation_space["goal"].shape[0] * (2 if "state" in observation_space.spaces else 1)
            if goal_input == "concat":
                self.goal_net = nn.Sequential(nn.Linear(d, goal_features), nn.ReLU())
            else:
                self.goal_net = nn.Linear(d, hidden)
                self.gru = nn.GRUCell(hidden, hidden)

    def one_hot(self, codes: torch.Tensor) -> torch.Tensor:
        """int[..., 3·F] codes of F frames → [..., 21·F] one-hot planes (the extractor's dtype), each frame's
        cell looked up in `cell_planes` by its three codes packed as one index: one write of the output,
        where zero-filling it and scattering the ones cost a third of the egocentric net's forward pass."""
        packed = (codes[..., 0::3] * VOCAB[1] + codes[..., 1::3]) * VOCAB[2] + codes[..., 2::3]
        return F.embedding(packed, self.cell_planes).flatten(-2)

    def grid_features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The grid net's output, float[B, ...] (`fc` flattens it)."""
        codes = torch.cat([obs[f] for f in self.frames], dim=1).long().permute(0, 2, 3, 1)  # [B, W, W, 3·F]
        if self.view is not None:
            codes = egocentric(codes, self.view)
        if self.net == "conv":
            return self.convs(self.one_hot(codes).permute(0, 3, 1, 2))
        if self.net == "paper":
            x = self.one_hot(codes)
            for layer in self.strided:
                x = F.relu(layer(windows3x3(x)))
            return x
        # The codes (small) go to patch order first, so the one-hot is built where the matmul reads it.
        b, w = codes.shape[0], codes.shape[1]
        one_hot = self.one_hot(patches(codes).view(b, w // 2, w // 2, 4, codes.shape[3])).flatten(3)  # [.., 84·F]
        return self.quads(patches(self.cells(one_hot)))

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        with torch.autocast(obs["grid"].device.type, dtype=torch.bfloat16, enabled=self.dtype == torch.bfloat16):
            return self._features(obs).float()

    def _features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        features = self.fc(self.grid_features(obs))
        if self.goal_net is not None:
            norm = unit_goal if self.goal_norm == "unit" else (lambda x: x)
            goal = norm(obs["goal"]) if "state" not in obs else torch.cat([norm(obs["goal"]), norm(obs["state"])], 1)
            if self.gru is None:
                features = torch.cat([features, self.goal_net(goal)], dim=1)
            else:
                features = self.gru(features, self.goal_net(goal))
        return torch.cat([features, obs["action"].to(features.dtype)], dim=1) if self.actions else features


class FlooredPolicy(MultiInputActorCriticPolicy):
    """SB3's actor-critic with each action's probability at least `action_floor` / A (see the module's doc)."""

    def __init__(self, *args, action_floor: float = 0.0, **kwargs):
        self.action_floor = action_floor
        super().__init__(*args, **kwargs)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        dist = super()._get_action_dist_from_latent(latent_pi)
        if self.action_floor > 0:
            probs = dist.distribution.probs
            dist.distribution = Categorical(probs=(1 - self.action_floor) * probs + self.action_floor / probs.shape[-1])
        return dist
