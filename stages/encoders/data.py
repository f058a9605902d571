"""Training data of the encoders: the video's frames once, the pair splits as index arrays.

Both stages read `frames.parquet` (stages.records.read_frames) and the pair
shards (stages.records.read_pairs, which checks every frame index against the
video); the VAE trains on the frames the pairs of each split touch, so its
splits hold the same mazes as the TDC's.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.errors import BadFileError
from stages.records import SPLITS, Frames, PairSplit, read_frames, read_pairs


@dataclass
class EncoderData:
    frames: Frames  # obs uint8[F, W, W, 3]
    pairs: dict[str, PairSplit]  # "train" / "val" / "test"

    def limit_val(self, size: int) -> EncoderData:
        """Keep the first `size` val pairs (0: all). Pairs are drawn i.i.d., so these are a fair sample."""
        if size and size < len(self.pairs["val"]):
            p = self.pairs["val"]
            self.pairs["val"] = PairSplit(*(getattr(p, f.name)[:size] for f in dataclasses.fields(p)))
        return self

    def split_frames(self, split: str) -> np.ndarray:
        """Sorted indices of the frames the pairs of `split` touch (the VAE's samples)."""
        p = self.pairs[split]
        return np.unique(np.concatenate([p.a, p.b]))

    def digest(self) -> str:
        """A hash of everything training reads: a checkpoint resumes only on the same data."""
        h = hashlib.blake2b(digest_size=16)
        h.update(np.ascontiguousarray(self.frames.obs).data)
        for s in SPLITS:
            p = self.pairs[s]
            for col in (p.a, p.b, p.bucket, p.same_maze):
                h.update(np.ascontiguousarray(col).data)
        return h.hexdigest()


def load_encoder_data(
    frames_path: str | Path, pairs_dir: str | Path, grid_size: int, buckets: list[tuple[int, int]] | None = None
) -> EncoderData:
    """Read the video and its pair splits (labels checked against `buckets` where given); errors name the
    file that is wrong."""
    frames_path, pairs_dir = Path(frames_path), Path(pairs_dir)
    frames = read_frames(frames_path)
    if frames.grid_size != grid_size:
        raise BadFileError(
            f"{frames_path}: frames of {frames.grid_size}x{frames.grid_size} grids, expected {grid_size}"
        )
    if not np.array_equal(frames.index, np.arange(len(frames))):
        raise BadFileError(f"{frames_path}: frame `index` is not 0..F-1 in order; pair indices could not address it")
    pairs = {}
    for s in SPLITS:
        split = read_pairs(pairs_dir / s, num_frames=len(frames), buckets=buckets)
        if len(split) == 0:
            raise BadFileError(f"{pairs_dir / s}: the split holds no pairs")
        pairs[s] = split
    return EncoderData(frames, pairs)
