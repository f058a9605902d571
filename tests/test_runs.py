"""An experiment's runs table: rows from real tiny run folders, mean ± std over seeds, bad folders."""

import json
import shutil

import pytest
from tiny import AGENT, DATASET, TASK, write_demos, write_encoder

from stages.agent.train import run_agent
from stages.errors import BadFileError, MissingFileError
from stages.evaluate import run_evaluate
from stages.params import EvaluateParams, PairsParams
from stages.report import unseen_mazes
from stages.runs import (
    COLUMNS,
    collect,
    comparison_png,
    curve_over_seeds,
    heldout_by_length,
    heldout_in_training,
    read_runs,
    read_tsv,
    redraw_agent_curves,
    summarise,
    timesteps_to_best,
    wall_seconds,
    write_runs,
)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """Two seeds of a tiny TDC agent, the first evaluated, as run folders of one experiment."""
    root = tmp_path_factory.mktemp("runs")
    demos = write_demos(root, "demos", DATASET)
    encoder = write_encoder(root / "tdc.safetensors", "tdc", 8, 8)
    exp = root / "exp"
    for seed in (0, 1):
        run = exp / "tiny" / "tdc" / f"seed{seed}"
        params = AGENT.model_copy(update=dict(seed=seed))
        run_agent("tiny", DATASET, "tdc", 4, TASK, params, demos, encoder, run / "model.zip", run / "agent")
        (run / "run.json").write_text(json.dumps({"dataset": "tiny", "reward": "tdc", "variant": "default",
                                                  "seed": seed, "encoder_md5": "e" * 32}))  # fmt: skip
    first = exp / "tiny/tdc/seed0"
    evaluation = EvaluateParams(seeds=2, train_mazes=6, heldout_mazes=3, gif_mazes=0)
    run_evaluate("tiny", DATASET, "tdc", 4, TASK, PairsParams(), evaluation, demos, encoder,
                 first / "model.zip", root / "rollouts.mcap", first / "eval")  # fmt: skip
    return exp


def test_runs_table_has_a_row_per_run_with_its_figures(experiment):
    rows = read_runs(write_runs(experiment))
    assert (experiment / "runs.tsv").read_text().splitlines()[0].split("\t") == list(COLUMNS)
    assert [(r["dataset"], r["reward"], r["variant"], r["seed"]) for r in rows] == [
        ("tiny", "tdc", "default", 0), ("tiny", "tdc", "default", 1)
    ]  # fmt: skip
    agent = json.loads((experiment / "tiny/tdc/seed0/agent/metrics.json").read_text())
    ev = json.loads((experiment / "tiny/tdc/seed0/eval/metrics.json").read_text())
    first, second = rows
    assert first["timesteps"] == 128 and first["max_checkpoint_best"] == agent["best"]["max_checkpoint"]
    assert first["heldout_solved"] == ev["heldout"]["deterministic"]["solved_fraction"]
    assert first["train_mazes_solved"] == ev["train"]["deterministic"]["mazes_solved"]
    assert first["train_max_checkpoint_sampled"] == ev["train"]["sampled"]["max_checkpoint"]["mean"]
    assert len(first["model_md5"]) == 32 and first["encoder_md5"] == "e" * 32
    assert second["heldout_solved"] is None  # not evaluated: an empty cell, not a zero
    curve = read_tsv(experiment / "tiny/tdc/seed0/agent/curves.tsv")
    reached = [r["timesteps"] for r in curve if r["max_checkpoint"] == first["max_checkpoint_best"]]
    assert first["timesteps_to_best"] == reached[0]
    mean, std, n = summarise(rows, "max_checkpoint_best")[("tiny", "tdc", "default")]
    values = [r["max_checkpoint_best"] for r in rows]
    assert n == 2 and mean == pytest.approx(sum(values) / 2)
    assert std == pytest.approx(abs(values[0] - values[1]) / 2**0.5)
    assert summarise(rows, "heldout_solved")[("tiny", "tdc", "default")][2] == 1


def test_a_run_whose_training_entered_a_held_out_maze_is_marked(experiment, tmp_path):
    from stages.report import runs_table

    ev = {"heldout_by_length": {"mazes": [{"maze": 905}, {"maze": 900}]}}
    assert heldout_in_training({"task": {"furthest_maze": 899}}, ev) == 0
    assert heldout_in_training({"task": {"furthest_maze": 900}}, ev) == 1
    assert heldout_in_training({"task": {}}, ev) is None  # a run from before furthest_maze
    assert heldout_in_training({"task": {"furthest_maze": 5}}, None) is None  # not evaluated
    rows = read_runs(write_runs(experiment))
    assert rows[0]["heldout_in_training"] == 0 and rows[1]["heldout_in_training"] is None  # seed 1: no eval
    assert "†" not in runs_table(experiment / "runs.tsv")
    path = tmp_path / "runs.tsv"
    lines = (experiment / "runs.tsv").read_text().splitlines()
    column = lines[0].split("\t").index("heldout_in_training")
    cells = lines[1].split("\t")
    cells[column] = "1"
    path.write_text("\n".join([lines[0], "\t".join(cells), *lines[2:]]) + "\n")
    assert "% †" in runs_table(path) and "not unseen" in runs_table(path)


def test_the_best_is_timed_where_the_curve_first_reaches_it():
    curve = [{"timesteps": t, "max_checkpoint": c} for t, c in ((10, None), (20, 3), (30, 7), (40, 7))]
    assert timesteps_to_best(curve, 7) == 30 and timesteps_to_best(curve, 3) == 20
    assert timesteps_to_best(curve, 8) is None and timesteps_to_best(None, 7) is None
    assert timesteps_to_best(curve, None) is None  # no best logged (a run too short for a checkpoint)
    assert timesteps_to_best([{"timesteps": 5, "max_checkpoint": 0}], 0) == 5


def test_a_sparse_run_has_no_max_checkpoint_cell(tmp_path):
    """The sparse agent is paid at maze goals only: its agent metrics' -1 is no figure, not a checkpoint."""
    demos = write_demos(tmp_path, "demos", DATASET)
    run = tmp_path / "exp/tiny/sparse/seed0"
    run_agent("tiny", DATASET, "sparse", 4, TASK, AGENT, demos, None, run / "model.zip", run / "agent")
    (run / "run.json").write_text(json.dumps({"dataset": "tiny", "reward": "sparse", "variant": "default",
                                              "seed": 0, "encoder_md5": None}))  # fmt: skip
    (row,) = collect(tmp_path / "exp")
    assert json.loads((run / "agent/metrics.json").read_text())["best"]["max_checkpoint"] == -1
    assert row["max_checkpoint_best"] is None and row["max_checkpoint_final"] is None
    assert row["timesteps_to_best"] is None


def test_a_run_in_the_older_flat_layout_gives_the_same_row_and_curves(experiment, tmp_path):
    """The experiments from before run folders keep the agent's metrics beside run.json, not in agent/."""
    flat = tmp_path / "flat/tiny/tdc/seed0"
    shutil.copytree(experiment / "tiny/tdc/seed0", flat)
    for f in (flat / "agent").iterdir():
        f.rename(flat / f.name)
    (flat / "agent").rmdir()
    (row,) = collect(tmp_path / "flat")
    assert row == next(r for r in collect(experiment) if r["seed"] == 0)
    shutil.copytree(experiment / "tiny/tdc/seed0", tmp_path / "seed0/tiny/tdc/seed0")  # the same run, agent/
    flat_curves = curve_over_seeds(tmp_path / "flat", "max_checkpoint")
    assert flat_curves and flat_curves == curve_over_seeds(tmp_path / "seed0", "max_checkpoint")
    comparison_png(tmp_path / "flat", tmp_path / "comparison.png")  # reads the curves where they are


def test_a_runs_goal_input_is_read_from_the_params_its_folder_keeps(experiment, tmp_path):
    exp = tmp_path / "exp"
    shutil.copytree(experiment / "tiny/tdc/seed1", exp / "control")
    assert collect(exp)[0]["goal_input"] is None  # a folder of before params.yaml: unknown
    (exp / "control/params.yaml").write_text("agent:\n  policy:\n    goal_input: none\n")
    assert collect(exp)[0]["goal_input"] == "none"
    assert read_runs(write_runs(exp))[0]["goal_input"] == "none"
    (exp / "control/params.yaml").write_text("agent: [\n")
    with pytest.raises(BadFileError, match=r"control/params\.yaml: not valid YAML"):
        collect(exp)


def test_bad_run_folders_name_the_file(experiment, tmp_path):
    with pytest.raises(MissingFileError, match="no run folder"):
        write_runs(tmp_path)
    bad = tmp_path / "exp"
    shutil.copytree(experiment / "tiny/tdc/seed1", bad / "run")
    (bad / "run/run.json").write_text(json.dumps({"dataset": "tiny"}))
    with pytest.raises(BadFileError, match=r"run\.json: lacks \['reward', 'variant', 'seed'\]"):
        write_runs(bad)
    (bad / "run/run.json").write_text("{not json")
    with pytest.raises(BadFileError, match=r"run\.json: not a readable JSON file"):
        write_runs(bad)


def test_wall_seconds_sum_each_rollouts_steps_over_its_rate():
    rows = [{"timesteps": 100, "steps_per_second": 50.0}, {"timesteps": 300, "steps_per_second": 100.0}]
    assert wall_seconds(rows) == [2.0, 4.0]


def test_the_comparison_figures_are_drawn(experiment, tmp_path):
    figure = comparison_png(experiment, tmp_path / "comparison.png")
    ax = figure.axes[0]  # the max checkpoint: the variant's two seeds as their mean, their range shaded
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["default (2 seeds)"] and len(ax.collections) == 1
    for name in ("comparison.png", "comparison_seconds.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_report_draws_each_unseen_mazes_experiment_over_its_seeds(experiment, tmp_path):
    exp = tmp_path / "reports/experiments/unseen_mazes_tiny"
    shutil.copytree(experiment, exp)
    write_runs(exp)
    ((key, points),) = curve_over_seeds(exp, "heldout_solved").items()
    assert key == ("tiny", "tdc", "default") and points[-1][0] == 128  # both seeds log it at their last rollout
    logged = [read_tsv(exp / f"tiny/tdc/seed{s}/agent/curves.tsv")[-1]["heldout_solved"] for s in (0, 1)]
    assert points[-1][1:] == (sum(logged) / 2, min(logged), max(logged))
    (exp / "tiny/tdc/seed0/eval/agent.gif").write_bytes(b"GIF89a")
    out = tmp_path / "reports/report"
    out.mkdir(parents=True)
    text = unseen_mazes(tmp_path, out)
    assert (out / "unseen_mazes_tiny_heldout.png").exists() and "held-out solved" in text
    assert "by quartile of the expert's length" in text  # the per-length table
    metrics = exp / "tiny/tdc/seed0/eval/metrics.json"
    solved = json.loads(metrics.read_text())["heldout"]["deterministic"]["solved_fraction"]
    assert ("agent.gif" in text) == (solved > 0)  # a best run that solves no held-out maze is not shown
    m = json.loads(metrics.read_text())
    m["heldout"]["deterministic"]["solved_fraction"] = 0.5
    metrics.write_text(json.dumps(m))
    write_runs(exp)
    text = unseen_mazes(tmp_path, out)
    assert "(experiments/unseen_mazes_tiny/tiny/tdc/seed0/eval/agent.gif)" in text  # the best (evaluated) run
    assert "The best tiny run (tdc default, seed 0: 50.0 % of held-out mazes)" in text  # one line per grid
    assert unseen_mazes(tmp_path / "elsewhere", out).startswith("_Not run")


def test_held_out_mazes_solved_by_the_experts_length_are_the_mean_over_seeds(experiment, tmp_path):
    exp = tmp_path / "exp"
    shutil.copytree(experiment, exp)
    first = json.loads((exp / "tiny/tdc/seed0/eval/metrics.json").read_text())
    quartiles = first["heldout_by_length"]["by_quartile"]
    assert sum(q["mazes"] for q in quartiles) == 3 and len(quartiles) == 3  # 3 held-out mazes, one a group
    other = json.loads(json.dumps(first))
    for q in other["heldout_by_length"]["by_quartile"]:
        q["solved"] = q["mazes"] - q["solved"]  # seed 1 solves exactly the mazes seed 0 does not
    (exp / "tiny/tdc/seed1/eval").mkdir()
    (exp / "tiny/tdc/seed1/eval/metrics.json").write_text(json.dumps(other))
    ((key, rows),) = heldout_by_length(exp)["tiny"].items()
    assert key == ("tiny", "tdc", "default")
    assert [(lo, hi, n) for lo, hi, _, n in rows] == [(*q["expert_actions"], q["mazes"]) for q in quartiles]
    assert [s for _, _, s, _ in rows] == [q["mazes"] / 2 for q in quartiles]
    other["heldout_by_length"]["by_quartile"][0]["expert_actions"][1] += 1  # another maze set
    (exp / "tiny/tdc/seed1/eval/metrics.json").write_text(json.dumps(other))
    with pytest.raises(BadFileError, match="evaluated on different held-out mazes"):
        heldout_by_length(exp)


def test_an_agent_runs_curves_redrawn_from_its_tsv_are_the_stages_own_bytes(experiment, tmp_path):
    copy = tmp_path / "exp"
    shutil.copytree(experiment, copy)
    for png in copy.rglob("curves.png"):
        png.unlink()
    written = redraw_agent_curves(copy)
    assert [p.relative_to(copy).as_posix() for p in written] == [f"tiny/tdc/seed{s}/agent/curves.png" for s in (0, 1)]
    for p in written:
        assert p.read_bytes() == (experiment / p.relative_to(copy)).read_bytes()


def test_a_folder_keeps_one_encoder_per_dataset_and_reward(tmp_path):
    from stages.collect import keep_encoder
    from stages.errors import BadFileError

    path = tmp_path / "encoders/maze8_10k/tdc.safetensors"
    keep_encoder(path, b"weights", "exp-a")
    keep_encoder(path, b"weights", "exp-b")  # the same file: kept once
    assert path.read_bytes() == b"weights" and [p.name for p in path.parent.iterdir()] == ["tdc.safetensors"]
    with pytest.raises(BadFileError, match="exp-c was trained with another encoder"):
        keep_encoder(path, b"other", "exp-c")
    assert path.read_bytes() == b"weights"
