"""Stage `report` on its own: missing stage outputs are reported as missing, an experiment's copy fills
Figure 10, and the paper's numbers are printed whatever we have. (tests/test_pipeline.py runs it on
real stage outputs, inside `dvc repro`.)"""

import json

import numpy as np

from stages.agent.train import agent_metrics, write_curves
from stages.atomic import write_json
from stages.paper import TABLE1
from stages.params import load_params
from stages.report import (
    EXPERIMENTS,
    FIGURE10,
    SEED_GRIDS,
    run_report,
    seed_grid_reading,
    stale_runs,
    variant_curves,
)


def test_with_nothing_built_every_section_says_so_and_prints_the_papers_numbers(tmp_path):
    params = load_params("params.yaml")
    summary = run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    assert summary == {"tdc_test_accuracy": {}, "rho_emb": {}, "agents": {}, "heldout_solved": {}}
    assert json.loads((tmp_path / "reports/summary.json").read_text()) == summary
    assert text.count("not built") >= 3 * len(params.datasets) and "not run" in text
    assert "Figure 10" in text and "**Not run yet.**" in text
    for accuracy in TABLE1.values():
        assert f"{100 * accuracy:.1f} %" in text


def test_figure_10_comes_from_the_experiments_committed_curves(tmp_path):
    params = load_params("params.yaml")
    dataset = params.datasets["maze16_10k"]
    for k, reward in enumerate(("sparse", "vae", "tdc")):  # curves and metrics as the agent stage writes them
        rows = [{"timesteps": 2048 * (i + 1), "episodes": 4 * i, "mean_steps_per_maze": 90.0 - 10 * i - k,
                 "max_checkpoint": i + k, "mazes_solved": 0.5 * i, "episode_return": float(i),
                 "steps_per_second": 1000.0} for i in range(5)]  # fmt: skip
        out = tmp_path / FIGURE10 / "maze16_10k" / reward
        out.mkdir(parents=True)
        write_curves(out / "curves.tsv", rows)
        write_json(out / "metrics.json", agent_metrics(rows, np.full(10, 40), dataset, reward, 8))
    source = {"experiment": "exp-test", "command": "dvc exp run -S checkpoint_every=8", "note": "a copy"}
    (tmp_path / FIGURE10 / "source.json").write_text(json.dumps(source))
    run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    assert "From experiment `exp-test`" in text and "Not run yet" not in text
    assert "| maze16_10k | TDC (ours) | 10,240 | 48 | 40 | ~40 | 6 (best 6) |" in text
    assert (tmp_path / "reports/report/figure10_maze16_10k_steps.png").stat().st_size > 0


def test_the_paper_budget_figures_are_drawn_over_the_committed_seeds(tmp_path):
    params = load_params("params.yaml")
    grid = tmp_path / EXPERIMENTS / SEED_GRIDS["paper"]
    grid.mkdir(parents=True)
    run_report(params, tmp_path)
    assert "Over seeds" not in (tmp_path / "reports/report.md").read_text()  # a grid with no run yet: nothing
    for reward in ("tdc", "vae"):
        for seed in (0, 1):  # run folders as stages.collect writes them: run.json, the agent stage's curves
            rows = [{"timesteps": 2048 * (i + 1), "episodes": 4 * i, "mean_steps_per_maze": 90.0 - 10 * i - seed,
                     "max_checkpoint": i + seed, "mazes_solved": 0.5 * i, "episode_return": float(i),
                     "steps_per_second": 1000.0} for i in range(5)]  # fmt: skip
            run = grid / "maze16_10k" / reward / f"paper_seed{seed}"
            (run / "agent").mkdir(parents=True)
            write_curves(run / "agent/curves.tsv", rows)
            write_json(run / "run.json", {"dataset": "maze16_10k", "reward": reward, "variant": "paper", "seed": seed})
    run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    budget = text[text.index("## Agents at the paper's budget") : text.index("## Evaluation")]
    assert f"Over seeds, `{EXPERIMENTS / SEED_GRIDS['paper']}`" in budget
    for figure in ("steps", "checkpoint"):
        assert f"(report/paper_budget_seeds_maze16_10k_{figure}.png)" in budget
        assert (tmp_path / f"reports/report/paper_budget_seeds_maze16_10k_{figure}.png").stat().st_size > 0
        assert not (tmp_path / f"reports/report/paper_budget_seeds_maze8_10k_{figure}.png").exists()  # no runs


def test_a_grid_with_two_variants_gets_a_set_of_figures_each_with_the_sparse_runs_in_both(tmp_path):
    params = load_params("params.yaml")
    grid = tmp_path / EXPERIMENTS / SEED_GRIDS["paper"]
    for reward, variant in (("tdc", "paper"), ("tdc", "raw_goal"), ("sparse", "paper")):
        rows = [{"timesteps": 2048 * (i + 1), "episodes": 4 * i, "mean_steps_per_maze": 90.0 - 10 * i,
                 "max_checkpoint": i, "mazes_solved": 0.5 * i, "episode_return": float(i),
                 "steps_per_second": 1000.0} for i in range(5)]  # fmt: skip
        run = grid / "maze16_10k" / reward / f"{variant}_seed0"
        (run / "agent").mkdir(parents=True)
        write_curves(run / "agent/curves.tsv", rows)
        write_json(run / "run.json", {"dataset": "maze16_10k", "reward": reward, "variant": variant, "seed": 0})
    run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    for variant in ("paper", "raw_goal"):
        assert f"Variant `{variant}`" in text
        assert (tmp_path / f"reports/report/paper_budget_seeds_{variant}_maze16_10k_steps.png").stat().st_size > 0
    curves = {("maze16_10k", "tdc", "paper"): [1], ("maze16_10k", "tdc", "raw_goal"): [2],
              ("maze16_10k", "sparse", "paper"): [3], ("maze8_10k", "tdc", "raw_goal"): [4]}  # fmt: skip
    assert variant_curves(curves, "maze16_10k", "raw_goal") == {"tdc": [2], "sparse": [3]}
    assert variant_curves(curves, "maze16_10k", "paper") == {"tdc": [1], "sparse": [3]}
    curves[("maze8_10k", "sparse", "other")] = [6]  # no embedding run of `paper` on 8x8: nothing drawn there
    assert variant_curves(curves, "maze8_10k", "paper") == {}
    assert variant_curves(curves, "maze8_10k", "raw_goal") == {"tdc": [4], "sparse": [6]}
    curves[("maze16_10k", "sparse", "raw_goal")] = [5]  # a sparse run of the variant's own settings: that one
    assert variant_curves(curves, "maze16_10k", "raw_goal") == {"tdc": [2], "sparse": [5]}
    assert variant_curves(curves, "maze16_10k", "paper") == {"tdc": [1], "sparse": [3]}


def test_the_default_budget_says_when_its_committed_runs_were_trained_for_another_budget():
    agent = load_params("params.yaml").agent.model_copy(update=dict(total_timesteps=1_000_000))
    runs = {"maze8_10k": {"tdc": ({"timesteps": 1_001_472}, []), "vae": (None, None)}}
    assert stale_runs(runs, agent) == ""  # PPO stops at the end of the rollout that passes the budget
    assert stale_runs({}, agent) == ""  # nothing run: the section says so itself
    said = stale_runs(runs, agent.model_copy(update=dict(total_timesteps=2_000_000)))
    assert "1,001,472 steps" in said and "dvc repro" in said


def test_the_reading_of_a_seed_grid_compares_the_tdc_with_the_vae_seed_by_seed():
    params = load_params("params.yaml")
    rows = [{"dataset": "maze8_10k", "reward": r, "variant": "raw_goal", "seed": k, "max_checkpoint_best": v}
            for r, values in (("tdc", [70, 30, 117]), ("vae", [49, 38])) for k, v in enumerate(values)]  # fmt: skip
    rows.append({"dataset": "maze8_10k", "reward": "sparse", "variant": "paper", "seed": 0, "max_checkpoint_best": -1})
    (line,) = seed_grid_reading(rows, "paper's budget", params)
    assert line.startswith("- **Agents, paper's budget, over seeds, variant `raw_goal`**")
    assert "maze8_10k: TDC 72.3 over 3 seeds (the paper: ~80), VAE 43.5 over 2 seeds (the paper: ~50)" in line
    assert "the TDC ahead in 1 of the 2 seeds both ran" in line and "level" not in line


def test_a_seed_grid_control_without_the_goal_input_is_named_so():
    params = load_params("params.yaml")
    rows = [{"dataset": "maze16_10k", "reward": "tdc", "variant": v, "seed": 0, "max_checkpoint_best": 160,
             "goal_input": g} for v, g in (("nogoal", "none"), ("ego", "concat"))]  # fmt: skip
    goal_fed, control = seed_grid_reading(rows, "paper's budget", params)  # in the variants' order
    assert "`nogoal`" in control and "does not see the checkpoint embedding" in control
    assert "`ego`" in goal_fed and "does not see" not in goal_fed


def test_a_seed_grid_level_at_the_best_says_which_got_there_sooner():
    params = load_params("params.yaml")
    rows = [{"dataset": "maze8_10k", "reward": r, "variant": "ego", "seed": k, "max_checkpoint_best": 23009,
             "timesteps_to_best": t} for r, times in (("tdc", [2_400_000, 3_000_000]), ("vae", [2_600_000, 2_900_000]))
            for k, t in enumerate(times)]  # fmt: skip
    (line,) = seed_grid_reading(rows, "paper's budget", params)
    assert "the TDC ahead in 0 of the 2 seeds both ran, level in 2 (the TDC there sooner in 1)" in line


def test_table_2_gives_each_pair_set_as_is_and_centred_and_names_the_nearest_to_the_papers(tmp_path):
    params = load_params("params.yaml")
    figures = lambda v: {"pearson_dt": v, "spearman_dt": v, "pearson_bfs": v + 0.1, "spearman_bfs": v}  # noqa: E731
    rho = {kind + c: figures(v + (0.2 if c else 0.0)) for kind, v in (("tdc", 0.5), ("vae", 0.3), ("raw", 0.2))
           for c in ("", "_centred")}  # fmt: skip
    test = {"k": {kind: {"cosine": 0.97} for kind in rho}, "rho": {"pair_task": rho, "within_maze": rho}}
    write_json(tmp_path / "reports/analysis/maze8_1k/metrics.json", {"test": test})
    summary = run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    assert (
        "| 8×8 ×1,000 | 0.97 / 0.97 | 0.5 / 0.7 | 0.6 / 0.8 | 0.6 / 0.8 | 0.2 / 0.4 | 0.3 / 0.5 | 1.0 / 0.739 / 0.314 |"
        in text
    )
    # 0.739: nearest is the pair task vs b − a, centred (0.7), not the BFS sets' 0.8 or 0.6.
    assert "The paper's ρ_emb is nearest to our maze8_1k: pair task, vs b − a, centred (0.7 against 0.739)." in text
    assert summary["rho_emb"] == {"maze8_1k": 0.5}


def test_the_reading_says_whether_tau_pays_exact_states_alone_from_the_analyses(tmp_path):
    params = load_params("params.yaml")  # τ = 1e-6
    sep = lambda tdc, vae: {"test": {"k": {}}, "state_separation": {  # noqa: E731
        "mazes": 2, "states": 9, "tdc": {"closest_states": tdc}, "vae": {"closest_states": vae}}}  # fmt: skip
    write_json(tmp_path / "reports/analysis/maze8_1k/metrics.json", sep(1.39, 0.117))
    run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    assert "a checkpoint pays only in its exact state under either encoder" in text
    assert "(maze8_1k TDC 1.39, VAE 0.117)" in text
    write_json(tmp_path / "reports/analysis/maze16_1k/metrics.json", sep(2.0, 0.0))  # two states at one point
    run_report(params, tmp_path)
    text = (tmp_path / "reports/report.md").read_text()
    assert "exact state under either encoder" not in text
    assert "a checkpoint can pay in a state other than its own" in text
    assert "maze8_1k TDC 1.39, VAE 0.117, maze16_1k TDC 2, VAE 0" in text
