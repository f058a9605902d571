"""Bad input files and params: each a one-line error that names the file (or key), never a traceback
or a silent run."""

import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from stages.errors import BadFileError
from stages.params import ParamsError, load_params, parse_params
from stages.records import PairSplit, read_mazes, read_mcap_frames, read_pairs, write_split

BUCKETS = [(0, 0), (1, 1), (2, 2), (3, 4), (5, 10)]


def one_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


def pairs_dir(tmp_path, **change):
    """A shard of six consistent pairs, with `change` applied to its columns."""
    a = np.array([0, 1, 2, 3, 4, 5], dtype=np.int64)
    dt = np.array([0, 1, 2, 3, 5, 10], dtype=np.int16)
    maze = np.zeros(6, dtype=np.int32)
    cols = dict(a=a, b=a + dt, dt=dt, bucket=np.array([0, 1, 2, 3, 4, 4], np.int8), same_maze=np.ones(6, bool),
                maze_a=maze, maze_b=maze)  # fmt: skip
    cols.update(change)
    write_split(tmp_path / "train", PairSplit(**cols), shard_rows=100)
    return tmp_path / "train"


def test_consistent_pairs_read(tmp_path):
    assert len(read_pairs(pairs_dir(tmp_path), num_frames=20, buckets=BUCKETS)) == 6


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(bucket=np.array([0, 1, 2, 3, 4, 3], np.int8)), r"1 pairs whose dt is outside its bucket .*row 5"),
        (dict(bucket=np.array([0, 1, 2, 3, 4, 7], np.int8)), r"1 pairs whose bucket is not one of the 5 buckets"),
        (dict(dt=np.array([0, 1, 2, 3, 5, 9], np.int16)), r"1 pairs whose dt is not b - a, e\.g\. row 5"),
        (dict(same_maze=np.zeros(6, bool)), r"6 pairs whose same_maze disagrees"),
    ],
)
def test_a_pair_shard_with_wrong_labels_is_refused_naming_it(tmp_path, change, message):
    with pytest.raises(BadFileError, match=r"train/part-0000\.parquet: " + message) as err:
        read_pairs(pairs_dir(tmp_path, **change), num_frames=20, buckets=BUCKETS)
    one_line(err)


def test_a_mazes_file_without_a_column_is_refused_naming_it(demos_dirs, tmp_path):
    _, demos = demos_dirs[8]
    table = pq.read_table(demos / "mazes.parquet").drop_columns(["first_frame"])
    pq.write_table(table, tmp_path / "mazes.parquet")
    with pytest.raises(BadFileError, match=r"mazes\.parquet: not a mazes file; it lacks the columns \['first_frame'\]"):
        read_mazes(tmp_path / "mazes.parquet")


def test_a_broken_mcap_is_refused_naming_it(demos_dirs, tmp_path):
    _, demos = demos_dirs[8]
    assert len(read_mcap_frames(demos / "demos.mcap")) > 0
    data = (demos / "demos.mcap").read_bytes()
    for name, body in [("half.mcap", data[: len(data) // 2]), ("noise.mcap", b"\x89MCAP0\r\n" + bytes(500))]:
        (tmp_path / name).write_bytes(body)
        with pytest.raises(BadFileError, match=rf"{name}: not a readable /demo/frame MCAP video") as err:
            read_mcap_frames(tmp_path / name)
        one_line(err)


def test_a_binary_params_file_is_one_line(tmp_path):
    (tmp_path / "params.yaml").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ParamsError, match=r"params\.yaml: not a text file") as err:
        load_params(tmp_path / "params.yaml")
    one_line(err)


def test_an_unknown_key_of_a_datasets_tdc_lists_the_tdc_keys(tmp_path):
    raw = yaml.safe_load(open("params.yaml"))
    raw["tdc_by_dataset"]["maze8_1k"] = {"epochz": 3}
    with pytest.raises(
        ParamsError, match=r"tdc_by_dataset\.maze8_1k: unknown key\(s\) \['epochz'\]; allowed: \['augment'"
    ):
        parse_params(raw)


def test_a_copied_demos_folder_still_reads(demos_dirs, tmp_path):
    """The checks accept what the stages write."""
    _, demos = demos_dirs[16]
    shutil.copytree(demos, tmp_path / "d")
    assert len(read_mazes(tmp_path / "d/mazes.parquet")) > 0
