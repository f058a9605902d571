"""The demonstration records and their files: `mazes.parquet`, `frames.parquet`, `demos.mcap`.

Each record type is defined once, as a tuple of `Column`s; the Arrow schema of
its Parquet file and the JSON schema of its MCAP channel are derived from it, and
so are the writers and readers below. Other stages read demos only through
`read_frames` / `read_mazes`.

frames.parquet: one row per frame, in video order
    index    int64   position in the flattened video (0 … F−1)
    maze_id  int32   maze the frame belongs to (0 … K−1, video order)
    t        int32   step within its maze, 0 = start
    obs      binary  W·W·3 bytes, minigrid full-grid encoding, [x][y][channel] order
    action   int8    action taken from this frame; null on a maze's last frame

demos.mcap: the same video for Foxglove, one clock (`FRAME_NS` per frame)
    /demo/frame  JSON (schema `rooms_maze.Frame`): every column above, obs base64
    /demo/image  JSON (schema `foxglove.CompressedImage`): PNG renders of the
                 frames of the first `demos.image_mazes` mazes
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from stages.atomic import atomic_path

#: Video clock: 10 frames per second, as minigrid's render_fps.
FRAME_NS = 100_000_000


@dataclass(frozen=True)
class Column:
    name: str
    arrow: pa.DataType
    doc: str
    nullable: bool = False

    @property
    def json(self) -> dict:
        """JSON-schema type of the column in MCAP messages (binary → base64 text)."""
        if pa.types.is_integer(self.arrow):
            t = {"type": "integer"}
        elif pa.types.is_boolean(self.arrow):
            t = {"type": "boolean"}
        elif pa.types.is_binary(self.arrow):
            t = {"type": "string", "contentEncoding": "base64"}
        else:
            t = {"type": "string"}
        if self.nullable:
            t["type"] = [t["type"], "null"]
        return t


FRAME_COLUMNS: tuple[Column, ...] = (
    Column("index", pa.int64(), "position in the flattened video"),
    Column("maze_id", pa.int32(), "maze the frame belongs to (video order)"),
    Column("t", pa.int32(), "step within its maze, 0 = start"),
    Column("obs", pa.binary(), "W*W*3 bytes: minigrid full-grid encoding (object, colour, state), [x][y][channel]"),
    Column("action", pa.int8(), "action taken from this frame (minigrid index); null on a maze's last frame", True),
)

MAZE_COLUMNS: tuple[Column, ...] = (
    Column("maze_id", pa.int32(), "0..K-1, video order"),
    Column("seed", pa.int64(), "gymnasium.make(env_id, min_rooms=, max_rooms=).reset(seed=seed) rebuilds the maze"),
    Column("env_id", pa.string(), "gymnasium id of the maze world"),
    Column("grid_size", pa.int16(), "N of the NxN grid"),
    Column("min_rooms", pa.int8(), "the env's min_rooms kwarg"),
    Column("max_rooms", pa.int8(), "the env's max_rooms kwarg"),
    Column("rooms", pa.int8(), "rooms in this maze"),
    Column("start_x", pa.int16(), "agent start x"),
    Column("start_y", pa.int16(), "agent start y"),
    Column("start_dir", pa.int8(), "agent start direction (0 right, 1 down, 2 left, 3 up)"),
    Column("goal_x", pa.int16(), "goal x"),
    Column("goal_y", pa.int16(), "goal y"),
    Column("prefix_length", pa.int16(), "random actions before the expert's plan"),
    Column("expert_length", pa.int32(), "actions in the expert's optimal plan (after the prefix)"),
    Column("first_frame", pa.int64(), "index of the maze's first frame in frames.parquet"),
)

PAIR_COLUMNS: tuple[Column, ...] = (
    Column("a", pa.int64(), "first frame: index into frames.parquet"),
    Column("b", pa.int64(), "second frame: index into frames.parquet, b >= a"),
    Column("dt", pa.int16(), "time difference b - a, in frames"),
    Column("bucket", pa.int8(), "index of dt's bucket in pairs.buckets (the class label)"),
    Column("same_maze", pa.bool_(), "both frames from one maze (else the pair straddles a maze boundary)"),
    Column("maze_a", pa.int32(), "maze of frame a"),
    Column("maze_b", pa.int32(), "maze of frame b"),
)


def arrow_schema(columns: Iterable[Column], **metadata: str) -> pa.Schema:
    return pa.schema(
        [pa.field(c.name, c.arrow, nullable=c.nullable) for c in columns],
        metadata=metadata or None,
    )


def json_schema(title: str, columns: Iterable[Column]) -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": {c.name: {**c.json, "description": c.doc} for c in columns},
        "required": [c.name for c in columns],
    }


# Foxglove's well-known image schema, JSON flavour.
COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


@dataclass
class Frames:
    """The video in memory: `obs` uint8[F, W, W, 3], the rest int arrays of length F."""

    index: np.ndarray
    maze_id: np.ndarray
    t: np.ndarray
    obs: np.ndarray
    action: np.ndarray  # int8, −1 where the parquet column is null

    @property
    def grid_size(self) -> int:
        return self.obs.shape[1]

    def __len__(self) -> int:
        return len(self.index)


# ---------------------------------------------------------------- Parquet

PARQUET_OPTS = dict(compression="zstd", compression_level=3)


def write_frames(path: Path, frames: Frames) -> None:
    n, w = len(frames), frames.grid_size
    obs = pa.FixedSizeBinaryArray.from_buffers(
        pa.binary(w * w * 3), n, [None, pa.py_buffer(np.ascontiguousarray(frames.obs).tobytes())]
    ).cast(pa.binary())
    action = pa.array(frames.action, type=pa.int8(), mask=frames.action < 0)
    table = pa.Table.from_arrays(
        [
            pa.array(frames.index, pa.int64()),
            pa.array(frames.maze_id, pa.int32()),
            pa.array(frames.t, pa.int32()),
            obs,
            action,
        ],
        schema=arrow_schema(FRAME_COLUMNS, grid_size=str(w)),
    )
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, row_group_size=65536, **PARQUET_OPTS)


def read_frames(path: Path) -> Frames:
    """Read `frames.parquet`; raise ValueError naming the file if it is not one."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no frames file (run the demos stage first)")
    table = pq.read_table(path)
    expected = [c.name for c in FRAME_COLUMNS]
    if table.column_names != expected or b"grid_size" not in (table.schema.metadata or {}):
        raise ValueError(f"{path}: not a frames file; columns {table.column_names}, expected {expected}")
    w = int(table.schema.metadata[b"grid_size"])
    obs_col = table.column("obs")
    if len(obs_col) and pc.any(pc.not_equal(pc.binary_length(obs_col), w * w * 3)).as_py():
        raise ValueError(f"{path}: obs entries must be {w * w * 3} bytes ({w}x{w}x3)")
    obs = np.frombuffer(bytearray(b"".join(obs_col.to_pylist())), dtype=np.uint8).reshape(-1, w, w, 3)
    return Frames(
        index=table.column("index").to_numpy(),
        maze_id=table.column("maze_id").to_numpy(),
        t=table.column("t").to_numpy(),
        obs=obs,
        action=table.column("action").fill_null(-1).to_numpy().astype(np.int8),
    )


def write_mazes(path: Path, rows: dict[str, list]) -> None:
    """rows: column name → values, one per maze."""
    table = pa.Table.from_pydict(
        {c.name: rows[c.name] for c in MAZE_COLUMNS},
        schema=arrow_schema(MAZE_COLUMNS),
    )
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, **PARQUET_OPTS)


def read_mazes(path: Path):
    """`mazes.parquet` as a pandas DataFrame."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no mazes file (run the demos stage first)")
    return pq.read_table(path).to_pandas()


# ---------------------------------------------------------------- MCAP

FRAME_TOPIC, IMAGE_TOPIC = "/demo/frame", "/demo/image"


def frame_message(frames: Frames, i: int) -> dict:
    return {
        "index": int(frames.index[i]),
        "maze_id": int(frames.maze_id[i]),
        "t": int(frames.t[i]),
        "obs": base64.b64encode(frames.obs[i].tobytes()).decode("ascii"),
        "action": None if frames.action[i] < 0 else int(frames.action[i]),
    }


def write_mcap(path: Path, frames: Frames, images: dict[int, bytes], progress=None) -> None:
    """Write the video; `images` maps frame index → PNG bytes (any subset of frames)."""
    from mcap.writer import CompressionType, Writer

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        writer.start(profile="", library="stages.records")
        dumps = lambda obj: json.dumps(obj, separators=(",", ":")).encode()  # noqa: E731
        frame_schema = writer.register_schema(
            "rooms_maze.Frame", "jsonschema", dumps(json_schema("rooms_maze.Frame", FRAME_COLUMNS))
        )
        image_schema = writer.register_schema("foxglove.CompressedImage", "jsonschema", dumps(COMPRESSED_IMAGE_SCHEMA))
        frame_ch = writer.register_channel(FRAME_TOPIC, "json", frame_schema, {"grid_size": str(frames.grid_size)})
        image_ch = writer.register_channel(IMAGE_TOPIC, "json", image_schema)
        for i in range(len(frames)):
            ns = int(frames.index[i]) * FRAME_NS
            writer.add_message(frame_ch, ns, dumps(frame_message(frames, i)), ns, sequence=i)
            if i in images:
                msg = {
                    "timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                    "frame_id": "maze",
                    "data": base64.b64encode(images[i]).decode("ascii"),
                    "format": "png",
                }
                writer.add_message(image_ch, ns, dumps(msg), ns, sequence=i)
            if progress is not None:
                progress.update(1)
        writer.finish()


def iter_mcap_frames(path: Path) -> Iterator[dict]:
    """The /demo/frame messages of a demos.mcap, decoded (obs as uint8[W, W, 3])."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[FRAME_TOPIC]):
            w = int(channel.metadata["grid_size"])
            rec = json.loads(message.data)
            rec["obs"] = np.frombuffer(base64.b64decode(rec["obs"]), np.uint8).reshape(w, w, 3)
            rec["log_time"] = message.log_time
            yield rec


def read_mcap_frames(path: Path) -> Frames:
    recs = list(iter_mcap_frames(path))
    col = lambda k, dt: np.array([r[k] if r[k] is not None else -1 for r in recs], dtype=dt)  # noqa: E731
    return Frames(
        index=col("index", np.int64),
        maze_id=col("maze_id", np.int32),
        t=col("t", np.int32),
        obs=np.stack([r["obs"] for r in recs]),
        action=col("action", np.int8),
    )


def iter_mcap_images(path: Path) -> Iterator[tuple[int, bytes]]:
    """(log_time, PNG bytes) of the /demo/image messages."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[IMAGE_TOPIC]):
            yield message.log_time, base64.b64decode(json.loads(message.data)["data"])
