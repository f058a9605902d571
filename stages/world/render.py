"""Pictures of observations, drawn with minigrid's own tile renderer.

Each distinct cell code (object, colour, state) of the observations is drawn
once by `minigrid.core.grid.Grid.render_tile`; frames are then assembled from
those tiles by array indexing, far faster than rendering the env per frame.
An observation does not show what lies under the agent, so the agent is drawn
on an empty tile (minigrid would draw an open door under it).
"""

from __future__ import annotations

import io

import numpy as np

from stages.world.maze import OBJ_AGENT


def render_frames(obs: np.ndarray, tile_px: int) -> np.ndarray:
    """uint8[F, W, W, 3] observations → uint8[F, W·px, W·px, 3] RGB images (rows = y)."""
    from minigrid.core.grid import Grid
    from minigrid.core.world_object import WorldObj

    obs = np.asarray(obs, dtype=np.uint8)
    codes = (obs[..., 0].astype(np.int32) << 16) | (obs[..., 1].astype(np.int32) << 8) | obs[..., 2]
    unique, inverse = np.unique(codes, return_inverse=True)
    tiles = np.empty((len(unique), tile_px, tile_px, 3), dtype=np.uint8)
    for i, code in enumerate(unique):
        kind, color, state = int(code) >> 16, (int(code) >> 8) & 0xFF, int(code) & 0xFF
        if kind == OBJ_AGENT:
            tiles[i] = Grid.render_tile(None, agent_dir=state, highlight=False, tile_size=tile_px)
        else:
            tiles[i] = Grid.render_tile(WorldObj.decode(kind, color, state), highlight=False, tile_size=tile_px)
    f, w = obs.shape[:2]
    img = tiles[inverse.reshape(f, w, w)]  # [F, x, y, py, px, 3]
    return img.transpose(0, 2, 3, 1, 4, 5).reshape(f, w * tile_px, w * tile_px, 3)


def png(rgb: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()
