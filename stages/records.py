"""The pipeline's records and their files: demos (`mazes.parquet`, `frames.parquet`,
`demos.mcap`), frame pairs (`part-NNNN.parquet` shards) and agent rollouts (`rollouts.mcap`).

Each record type is defined once, as a tuple of `Column`s; the Arrow schema of
its Parquet file and the JSON schema of its MCAP channel are derived from it, and
so are the writers and readers below. Stages read each other's files only
through this module.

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

rollouts.mcap: an agent's evaluation episodes, one after another on the same clock
    /agent/frame  JSON (schema `rooms_maze.AgentFrame`): the frame columns (index =
                  position in the file, maze_id = the dataset's maze) and ROLLOUT_COLUMNS
    /agent/image  as /demo/image, the checkpoint the agent heads to outlined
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
from stages.errors import BadFileError, MissingFileError
from stages.params import PairsParams, ParamsError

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
        elif pa.types.is_floating(self.arrow):
            t = {"type": "number"}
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

#: What an agent's rollout frame holds besides FRAME_COLUMNS (−1 stands for null in the arrays).
ROLLOUT_COLUMNS: tuple[Column, ...] = (
    Column("condition", pa.string(), "train (the training sequence), heldout (one test maze), heldout_sequence"),
    Column("seed", pa.int32(), "seed of the sampled actions; null = deterministic (the most likely action)", True),
    Column("episode", pa.int32(), "the episode's number in the file"),
    Column("checkpoint", pa.int32(), "checkpoint the agent heads to (index in its sequence); null: none", True),
    Column("reward", pa.float32(), "reward the action got; 0 on an episode's last frame"),
    Column(
        "observed", pa.bool_(), "false: a maze's goal frame, shown but not observed (the policy sees the next start)"
    ),
)


@dataclass(frozen=True)
class Recording:
    """The topics and frame schema of one kind of MCAP video."""

    prefix: str  # topics <prefix>/frame and <prefix>/image
    schema: str
    columns: tuple[Column, ...]

    @property
    def frame_topic(self) -> str:
        return f"{self.prefix}/frame"

    @property
    def image_topic(self) -> str:
        return f"{self.prefix}/image"


DEMO = Recording("/demo", "rooms_maze.Frame", FRAME_COLUMNS)
ROLLOUT = Recording("/agent", "rooms_maze.AgentFrame", FRAME_COLUMNS + ROLLOUT_COLUMNS)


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
        raise MissingFileError(f"{path}: no frames file (run the demos stage first)")
    table = _read_parquet(path)
    expected = [c.name for c in FRAME_COLUMNS]
    if table.column_names != expected or b"grid_size" not in (table.schema.metadata or {}):
        raise BadFileError(f"{path}: not a frames file; columns {table.column_names}, expected {expected}")
    w = int(table.schema.metadata[b"grid_size"])
    obs_col = table.column("obs")
    if len(obs_col) and pc.any(pc.not_equal(pc.binary_length(obs_col), w * w * 3)).as_py():
        raise BadFileError(f"{path}: obs entries must be {w * w * 3} bytes ({w}x{w}x3)")
    obs = _binary_rows(obs_col, w * w * 3).reshape(-1, w, w, 3)
    return Frames(
        index=table.column("index").to_numpy(),
        maze_id=table.column("maze_id").to_numpy(),
        t=table.column("t").to_numpy(),
        obs=obs,
        action=table.column("action").fill_null(-1).to_numpy().astype(np.int8),
    )


def _read_parquet(path: Path) -> pa.Table:
    """The table of a Parquet file; BadFileError naming the file if it is truncated or not Parquet."""
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise BadFileError(f"{path}: not a readable Parquet file ({e})") from e


def _binary_rows(column: pa.ChunkedArray, width: int) -> np.ndarray:
    """A binary column whose entries all hold `width` bytes, as uint8[N, width] (a copy of its buffer)."""
    arr = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    if len(arr) == 0:
        return np.zeros((0, width), np.uint8)
    offsets = np.frombuffer(arr.buffers()[1], np.int32, len(arr) + 1, arr.offset * 4)
    data = np.frombuffer(arr.buffers()[2], np.uint8)[offsets[0] : offsets[-1]]
    return data.reshape(len(arr), width).copy()


def select_mazes(frames: Frames, mazes, ids: np.ndarray):
    """The video of mazes `ids` alone, in that order: (Frames, mazes rows), renumbered from 0 as a
    video of its own; each maze's original id stays in column `source_maze` of the rows."""
    ids = np.asarray(ids, dtype=np.int64)
    first = mazes.first_frame.to_numpy()[ids]
    lengths = np.append(mazes.first_frame.to_numpy(), len(frames))[ids + 1] - first
    take = np.concatenate([np.arange(f, f + n) for f, n in zip(first, lengths)]) if len(ids) else np.zeros(0, int)
    rows = mazes.iloc[ids].reset_index(drop=True).copy()
    rows["source_maze"] = rows.maze_id
    rows["maze_id"] = np.arange(len(ids), dtype=np.int32)
    rows["first_frame"] = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    sub = Frames(
        index=np.arange(len(take), dtype=np.int64),
        maze_id=np.repeat(np.arange(len(ids), dtype=np.int32), lengths),
        t=frames.t[take],
        obs=frames.obs[take],
        action=frames.action[take],
    )
    return sub, rows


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
        raise MissingFileError(f"{path}: no mazes file (run the demos stage first)")
    table = _read_parquet(path)
    missing = [c.name for c in MAZE_COLUMNS if c.name not in table.column_names]
    if missing:
        raise BadFileError(f"{path}: not a mazes file; it lacks the columns {missing}")
    return table.to_pandas()


# ---------------------------------------------------------------- pairs

SPLITS = ("train", "val", "test")


@dataclass
class PairSplit:
    """The pairs of one split as numpy arrays (columns: records.PAIR_COLUMNS)."""

    a: np.ndarray
    b: np.ndarray
    dt: np.ndarray
    bucket: np.ndarray
    same_maze: np.ndarray
    maze_a: np.ndarray
    maze_b: np.ndarray

    def __len__(self) -> int:
        return len(self.a)


@dataclass(frozen=True)
class VideoRange:
    """The part of the video a split samples from: frames [lo, hi) = mazes [maze_lo, maze_hi)."""

    lo: int
    hi: int
    maze_lo: int
    maze_hi: int


def split_ranges(first_frame: np.ndarray, num_frames: int, pairs: PairsParams) -> dict[str, VideoRange]:
    """Which frames each split draws from; raises ParamsError if a split gets no maze."""
    k = len(first_frame)
    bounds = np.append(first_frame, num_frames)
    if pairs.split == "video":
        return {s: VideoRange(0, num_frames, 0, k) for s in SPLITS}
    n_train = round(k * pairs.fractions.train)
    n_val = round(k * pairs.fractions.val)
    counts = {"train": n_train, "val": n_val, "test": k - n_train - n_val}
    ranges, start = {}, 0
    for s in SPLITS:
        if counts[s] < 1:
            raise ParamsError(
                f"pairs.fractions.{s} = {getattr(pairs.fractions, s)}: leaves no maze of {k} for the {s} split"
            )
        end = start + counts[s]
        ranges[s] = VideoRange(int(bounds[start]), int(bounds[end]), start, end)
        start = end
    return ranges


def write_split(directory: Path, split: PairSplit, shard_rows: int) -> None:
    directory.mkdir(parents=True)
    schema = arrow_schema(PAIR_COLUMNS)
    for part, start in enumerate(range(0, len(split), shard_rows)):
        rows = slice(start, start + shard_rows)
        table = pa.Table.from_arrays(
            [pa.array(getattr(split, c.name)[rows], c.arrow) for c in PAIR_COLUMNS], schema=schema
        )
        pq.write_table(table, directory / f"part-{part:04d}.parquet", **PARQUET_OPTS)


def read_pairs(
    split_dir: str | Path, num_frames: int | None = None, buckets: list[tuple[int, int]] | None = None
) -> PairSplit:
    """All shards of one split, in order, each checked: `dt` = b − a and `same_maze` = (maze_a = maze_b);
    with `num_frames`, every index exists; with `buckets` (inclusive (lo, hi) each, `pairs.bucket_ranges`),
    every `bucket` is the one its `dt` falls in."""
    split_dir = Path(split_dir)
    shards = sorted(split_dir.glob("part-*.parquet"))
    if not shards:
        raise MissingFileError(f"{split_dir}: no pair shards (part-*.parquet); run the pairs stage first")
    expected = [c.name for c in PAIR_COLUMNS]
    parts = []
    for shard in shards:
        table = _read_parquet(shard)
        if table.column_names != expected:
            raise BadFileError(f"{shard}: not a pair shard; columns {table.column_names}, expected {expected}")
        cols = {c: table[c].to_numpy() for c in expected}
        if num_frames is not None and len(table):
            top = max(cols["a"].max(), cols["b"].max())
            if top >= num_frames or cols["a"].min() < 0:
                raise BadFileError(f"{shard}: references frame {top}, but the video has {num_frames} frames")
        _check_labels(shard, cols, buckets)
        parts.append(cols)
    return PairSplit(**{c: np.concatenate([p[c] for p in parts]) for c in expected})


def _check_labels(shard: Path, p: dict[str, np.ndarray], buckets: list[tuple[int, int]] | None) -> None:
    """A shard's labels agree with its frame indices (and the buckets): a wrong one names its first row."""

    def fail(wrong: np.ndarray, what: str):
        if wrong.any():
            i = int(np.flatnonzero(wrong)[0])
            row = {k: p[k][i].item() for k in ("a", "b", "dt", "bucket")}
            raise BadFileError(f"{shard}: {wrong.sum()} pairs whose {what}, e.g. row {i} {row}")

    fail(p["dt"] != p["b"] - p["a"], "dt is not b - a")
    fail(p["same_maze"] != (p["maze_a"] == p["maze_b"]), "same_maze disagrees with maze_a and maze_b")
    if buckets is not None:
        fail((p["bucket"] < 0) | (p["bucket"] >= len(buckets)), f"bucket is not one of the {len(buckets)} buckets")
        lo, hi = np.array(buckets).T
        fail((p["dt"] < lo[p["bucket"]]) | (p["dt"] > hi[p["bucket"]]), "dt is outside its bucket (pairs.buckets)")


# ---------------------------------------------------------------- MCAP

FRAME_TOPIC, IMAGE_TOPIC = DEMO.frame_topic, DEMO.image_topic


def _json_value(column: Column, v):
    """An array entry as its MCAP JSON value (−1 → null in nullable columns)."""
    if pa.types.is_boolean(column.arrow):
        return bool(v)
    if pa.types.is_floating(column.arrow):
        return float(v)
    if pa.types.is_integer(column.arrow):
        return None if column.nullable and v < 0 else int(v)
    return v if isinstance(v, str) else str(v)


def frame_message(frames: Frames, i: int) -> dict:
    return {
        "index": int(frames.index[i]),
        "maze_id": int(frames.maze_id[i]),
        "t": int(frames.t[i]),
        "obs": base64.b64encode(frames.obs[i].tobytes()).decode("ascii"),
        "action": None if frames.action[i] < 0 else int(frames.action[i]),
    }


def write_mcap(
    path: Path,
    frames: Frames,
    images: dict[int, bytes],
    progress=None,
    recording: Recording = DEMO,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Write a video; `images` maps frame index → PNG bytes (any subset of frames); `extra` holds one
    array per column of `recording` beyond FRAME_COLUMNS."""
    from mcap.writer import CompressionType, Writer

    more = recording.columns[len(FRAME_COLUMNS) :]
    extra = extra or {}
    if sorted(extra) != sorted(c.name for c in more):
        raise ValueError(f"{recording.schema}: extra columns {sorted(extra)}, expected {[c.name for c in more]}")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        writer.start(profile="", library="stages.records")
        dumps = lambda obj: json.dumps(obj, separators=(",", ":")).encode()  # noqa: E731
        frame_schema = writer.register_schema(
            recording.schema, "jsonschema", dumps(json_schema(recording.schema, recording.columns))
        )
        image_schema = writer.register_schema("foxglove.CompressedImage", "jsonschema", dumps(COMPRESSED_IMAGE_SCHEMA))
        frame_ch = writer.register_channel(
            recording.frame_topic, "json", frame_schema, {"grid_size": str(frames.grid_size)}
        )
        image_ch = writer.register_channel(recording.image_topic, "json", image_schema)
        for i in range(len(frames)):
            ns = int(frames.index[i]) * FRAME_NS
            msg = frame_message(frames, i)
            for c in more:
                msg[c.name] = _json_value(c, extra[c.name][i])
            writer.add_message(frame_ch, ns, dumps(msg), ns, sequence=i)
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


def iter_mcap_frames(path: Path, recording: Recording = DEMO) -> Iterator[dict]:
    """The frame messages of an MCAP video, decoded (obs as uint8[W, W, 3]), every column kept."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    if not Path(path).exists():
        raise MissingFileError(f"{path}: no MCAP file")
    with open(path, "rb") as f:
        try:
            for _, channel, message in make_reader(f).iter_messages(topics=[recording.frame_topic]):
                w = int(channel.metadata["grid_size"])
                rec = json.loads(message.data)
                rec["obs"] = np.frombuffer(base64.b64decode(rec["obs"]), np.uint8).reshape(w, w, 3)
                rec["log_time"] = message.log_time
                yield rec
        except (McapError, KeyError, ValueError, EOFError) as e:
            what = f"{type(e).__name__}: {e}"
            raise BadFileError(f"{path}: not a readable {recording.frame_topic} MCAP video ({what})") from None


def read_mcap_frames(path: Path, recording: Recording = DEMO) -> Frames:
    recs = list(iter_mcap_frames(path, recording))
    col = lambda k, dt: np.array([r[k] if r[k] is not None else -1 for r in recs], dtype=dt)  # noqa: E731
    return Frames(
        index=col("index", np.int64),
        maze_id=col("maze_id", np.int32),
        t=col("t", np.int32),
        obs=np.stack([r["obs"] for r in recs]),
        action=col("action", np.int8),
    )


def iter_mcap_images(path: Path, recording: Recording = DEMO) -> Iterator[tuple[int, bytes]]:
    """(log_time, PNG bytes) of the image messages."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[recording.image_topic]):
            yield message.log_time, base64.b64decode(json.loads(message.data)["data"])
