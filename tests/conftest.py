import pytest

import stages  # noqa: F401  (registers the environments)
from stages.params import DatasetParams, DemosParams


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
