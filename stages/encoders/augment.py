"""The maze's symmetries as data augmentation: the 8 rotations and mirror images of a grid.

A mirrored or rotated maze is a maze of the same world, and the expert's video
of it, mirrored or rotated alike, is an optimal video there (a left turn becomes
a right one, a step stays a step): so the time difference of a frame pair, and
its bucket, is the same after one transform of both frames. Training on
transformed pairs shows the TDC 8× the mazes, which is what limits it on 1 000
mazes (it fits the 800 training mazes, not the unseen ones).

A transform moves the cells and turns the agent's direction with them: the
agent's cell holds its direction (minigrid: 0 right +x, 1 down +y, 2 left, 3 up)
in the state channel; doors' states do not turn.
"""

from __future__ import annotations

import numpy as np
import torch

from stages.world.maze import OBJ_AGENT

#: Direction maps of the three generators, on frames indexed [x][y].
_TRANSPOSE = np.array([1, 0, 3, 2])  # x <-> y: right <-> down, left <-> up
_FLIP_X = np.array([2, 1, 0, 3])  # x -> W-1-x: right <-> left
_FLIP_Y = np.array([0, 3, 2, 1])  # y -> W-1-y: down <-> up


def dihedral_tables(w: int) -> tuple[np.ndarray, np.ndarray]:
    """int64[8, W*W] source cell of each output cell, and int64[8, 4] new direction of each old one.

    Transform k: transpose if bit 0, then flip x if bit 1, then flip y if bit 2; k = 0 is the identity.
    """
    cells, dirs = [], []
    for k in range(8):
        src, d = np.arange(w * w).reshape(w, w), np.arange(4)
        if k & 1:
            src, d = src.T, _TRANSPOSE[d]
        if k & 2:
            src, d = src[::-1, :], _FLIP_X[d]
        if k & 4:
            src, d = src[:, ::-1], _FLIP_Y[d]
        cells.append(src.ravel())
        dirs.append(d)
    return np.stack(cells), np.stack(dirs)


class Dihedral:
    """Applies one random transform per sample to a batch, alike to all frames of the sample."""

    def __init__(self, grid_size: int, device: torch.device):
        cells, dirs = dihedral_tables(grid_size)
        self.cells = torch.from_numpy(cells).to(device)
        self.dirs = torch.from_numpy(dirs).to(device=device, dtype=torch.uint8)

    def draw(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """int64[n] transform indices."""
        return torch.randint(0, 8, (n,), generator=generator, device=generator.device)

    def __call__(self, obs: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """uint8[N, W, W, 3] frames, sample i under transform k[i]."""
        n, w = obs.shape[0], obs.shape[1]
        src = self.cells[k].unsqueeze(-1).expand(n, w * w, 3)
        out = obs.reshape(n, w * w, 3).gather(1, src).reshape(obs.shape)
        turned = self.dirs[k].gather(1, out[..., 2].reshape(n, -1).long().clamp(max=3)).reshape(out.shape[:3])
        state = torch.where(out[..., 0] == OBJ_AGENT, turned, out[..., 2])
        return torch.cat([out[..., :2], state.unsqueeze(-1)], dim=-1)
