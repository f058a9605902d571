"""Bad parameters fail at load, naming the key and the allowed range."""

import copy

import pytest
import yaml

from stages.params import ParamsError, load_params, parse_params

GOOD = {
    "checkpoint_every": 4,
    "datasets": {"maze8": {"grid_size": 8, "mazes": 10, "min_rooms": 1, "max_rooms": 2, "seed": 1}},
    "demos": {"random_prefix": 0, "image_mazes": 1, "image_tile_px": 4},
}


def with_change(path: str, value):
    raw = copy.deepcopy(GOOD)
    *parents, last = path.split(".")
    node = raw
    for p in parents:
        node = node[p]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return raw


def test_good_params_load():
    p = parse_params(GOOD)
    assert p.dataset("maze8").mazes == 10
    assert p.checkpoint_every == 4


def test_repository_params_yaml_is_valid():
    p = load_params("params.yaml")
    assert {d.grid_size for d in p.datasets.values()} == {8, 16}


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("datasets.maze8.mazes", 0, r"datasets\.maze8\.mazes = 0: must be greater than or equal to 1"),
        ("datasets.maze8.max_rooms", 4, r"datasets\.maze8\.max_rooms = 4: at most 3 rooms fit a 8x8 grid"),
        ("datasets.maze8.min_rooms", 0, r"datasets\.maze8\.min_rooms = 0: must be greater than or equal to 1"),
        ("datasets.maze8.grid_size", 12, r"datasets\.maze8\.grid_size = 12: must be 8 or 16"),
        ("datasets.maze8.mazes", "ten", r"datasets\.maze8\.mazes = 'ten': must be a valid integer"),
        ("datasets.maze8.mazes", 2.5, r"datasets\.maze8\.mazes = 2\.5: must be a valid integer"),
        ("datasets.maze8.mazes", True, r"datasets\.maze8\.mazes = True: must be a valid integer"),
        (
            "datasets.maze8.colour",
            "red",
            r"datasets\.maze8: unknown key\(s\) \['colour'\]; allowed: \['grid_size', 'max_rooms'",
        ),
        ("datasets.maze8.seed", KeyError, r"datasets\.maze8\.seed: missing \(required\)"),
        ("datasets", {}, r"datasets: at least one dataset is needed"),
        ("datasets", [1, 2], r"datasets = \[1, 2\]: must be a valid dictionary"),
        ("checkpoint_every", 0, r"checkpoint_every = 0: must be greater than or equal to 1"),
        ("demos.random_prefix", -1, r"demos\.random_prefix = -1: must be greater than or equal to 0"),
        ("demos.image_tile_px", 0, r"demos\.image_tile_px = 0: must be greater than or equal to 1"),
        ("demos.speed", 3, r"demos: unknown key\(s\) \['speed'\]"),
        ("pairs_typo", {}, r"params: unknown key\(s\) \['pairs_typo'\]"),
        ("demos.image_mazes", 1e9, r"demos\.image_mazes = 1000000000\.0: must be a valid integer"),
        ("task", {"tau": "1e-6"}, r"task\.tau = '1e-6': must be a valid number \(YAML reads 1e-6 as text"),
        ("demos.image_tile_px", 65, r"demos\.image_tile_px = 65: must be less than or equal to 64"),
    ],
)
def test_bad_params_name_the_key(path, value, message):
    with pytest.raises(ParamsError, match=message):
        parse_params(with_change(path, value))


def test_min_rooms_above_max_rooms():
    raw = with_change("datasets.maze8.min_rooms", 2)
    raw["datasets"]["maze8"]["max_rooms"] = 1
    with pytest.raises(ParamsError, match=r"datasets\.maze8\.min_rooms = 2 exceeds max_rooms = 1"):
        parse_params(raw)


def test_unknown_dataset_and_files(tmp_path):
    with pytest.raises(ParamsError, match=r"datasets\.nope: no such dataset; known: \['maze8'\]"):
        parse_params(GOOD).dataset("nope")
    with pytest.raises(ParamsError, match="parameters file not found"):
        load_params(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("datasets: [unclosed\n")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(bad)


def test_bad_params_write_nothing(tmp_path, monkeypatch):
    """The stage's main validates before any output exists."""
    from stages import demos

    (tmp_path / "params.yaml").write_text(yaml.safe_dump(with_change("datasets.maze8.max_rooms", 9)))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParamsError, match="max_rooms = 9"):
        demos.main(["maze8"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]


def test_the_documented_paper_recipe_command_gives_the_papers_tdc_training():
    """params.yaml's comment gives the `dvc exp run -S ...` of the paper's budget and recipe: applied
    to params.yaml, it must leave nothing of the encoders' optimisation that differs from the paper."""
    from pathlib import Path

    from stages.tdc import differences_from_paper_recipe

    text = Path("params.yaml").read_text()
    overrides = [tok for line in text.splitlines() if line.lstrip().startswith("#") for tok in line.split()
                 if "=" in tok and tok.split("=")[0].startswith(("tdc.", "tdc_by_dataset.", "vae."))]  # fmt: skip
    raw = yaml.safe_load(text)
    for tok in overrides:
        key, value = tok.split("=")
        *path, field = key.split(".")
        section = raw
        for part in path:
            section = section[part]
        section[field] = yaml.safe_load(value)
    params = parse_params(raw)
    for name in params.datasets:  # every dataset's TDC, its own budget undone
        tdc = params.tdc_for(name)
        assert differences_from_paper_recipe(tdc) == [] and tdc.augment == "none", name
        assert (tdc.lr, tdc.schedule, tdc.epochs, tdc.epoch_size, tdc.val_size) == (1e-4, "constant", 15, 0, 0), name
    assert params.vae.epochs == 15 and params.vae.epoch_size == 0
    assert differences_from_paper_recipe(load_params("params.yaml").tdc) != []  # the default departs, and says so


def test_a_stage_command_line_says_a_bad_input_in_one_line(tmp_path):
    """The project's own errors reach the user as `error: <message>` and exit status 1, no traceback."""
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "params.yaml").write_text(yaml.safe_dump(with_change("datasets.maze8.max_rooms", 9)))
    root = Path(__file__).resolve().parents[1]
    run = lambda *args: subprocess.run(  # noqa: E731
        [sys.executable, "-m", *args], cwd=tmp_path, capture_output=True, text=True, env={"PYTHONPATH": str(root)}
    )
    bad = run("stages.demos", "maze8")
    assert bad.returncode == 1
    assert bad.stderr == "error: datasets.maze8.max_rooms = 9: at most 3 rooms fit a 8x8 grid\n"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(GOOD))
    missing = run("stages.pairs", "maze8")  # its demos were never made
    assert missing.returncode == 1
    assert (
        missing.stderr.startswith("error: data/demos/maze8/frames.parquet: no frames file")
        and missing.stderr.count("\n") == 1
    )


def test_a_datasets_own_tdc_keys_are_checked_and_applied():
    raw = yaml.safe_load(open("params.yaml"))
    params = parse_params(raw)
    assert params.tdc_for("maze16_10k").epochs != params.tdc.epochs  # its own budget
    assert params.tdc_for("maze8_1k") == params.tdc
    bad = {**raw, "tdc_by_dataset": {**raw["tdc_by_dataset"], "maze16_10k": {"epochs": 0}}}
    with pytest.raises(ParamsError, match=r"tdc_by_dataset\.maze16_10k\.epochs = 0: must be greater"):
        parse_params(bad)
    bad = {**raw, "tdc_by_dataset": {**raw["tdc_by_dataset"], "maze16_10k": {"epoch": 9}}}
    with pytest.raises(ParamsError, match=r"tdc_by_dataset\.maze16_10k: unknown key\(s\) \['epoch'\]"):
        parse_params(bad)
    missing = {**raw, "tdc_by_dataset": {"maze8_1k": {}}}
    with pytest.raises(ParamsError, match="tdc_by_dataset: needs one entry per dataset"):
        parse_params(missing)
