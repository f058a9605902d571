from pathlib import Path

import pytest
from tiny import write_demos

import stages  # noqa: F401  (registers the environments)
from stages.params import DatasetParams, DemosParams

#: The tiny demos datasets most test modules share (`demos_dirs`): real demos of both grid sizes.
TINY_WORLDS = {
    8: DatasetParams(grid_size=8, mazes=6, min_rooms=1, max_rooms=2, seed=7),
    16: DatasetParams(grid_size=16, mazes=3, min_rooms=3, max_rooms=6, seed=9),
}


@pytest.fixture(scope="session")
def demos_dirs(tmp_path_factory) -> dict[int, tuple[DatasetParams, Path]]:
    """grid size → (dataset, its demos folder), built once per session by the real demos stage."""
    root = tmp_path_factory.mktemp("demos")
    return {size: (ds, write_demos(root, str(size), ds)) for size, ds in TINY_WORLDS.items()}


@pytest.fixture
def tiny_datasets() -> dict[str, DatasetParams]:
    """Tiny datasets of both grid sizes, for smoke runs."""
    return {
        "tiny8": DatasetParams(grid_size=8, mazes=12, min_rooms=1, max_rooms=2, seed=7),
        "tiny16": DatasetParams(grid_size=16, mazes=4, min_rooms=3, max_rooms=6, seed=9),
    }


@pytest.fixture
def tiny_demos() -> DemosParams:
    return DemosParams(random_prefix=0, image_mazes=2, image_tile_px=4)
