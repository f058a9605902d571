"""Stage `report`: every table and figure of the paper, ours beside the paper's, in `reports/report.md`.

Reads what the other stages wrote under `reports/` (and, for Figure 10 and the paper-budget runs,
the experiments' results committed under `reports/experiments/`) and writes
    reports/report.md      the tables, the figures, the parameters behind them, a short reading
    reports/report/*.png   Figure 7 (16×16 TDC training), Figures 8-11 (agents), the paper-budget agents
    reports/summary.json   the headline numbers, a DVC metric: `dvc exp show` reads them
A stage output that is missing is reported as missing, not skipped silently.

    python -m stages.report            # what `dvc repro` runs
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from stages.atomic import atomic_path, write_json
from stages.encoders.kinds import KINDS, PAYING
from stages.errors import run_cli
from stages.paper import AGENTS, BUDGET, FIGURE7, TABLE1, TABLE2
from stages.params import AgentParams, Params, load_params
from stages.paths import DatasetPaths
from stages.plots import BLUE, GREEN, ORANGE, PALETTE, Panel, Reference, Series, line_panels, palette
from stages.runs import curve_over_seeds, heldout_by_length, read_runs, read_tsv, summarise

#: Each reward's label and colour: the baseline, then each encoder that pays (encoders/kinds.py).
REWARDS = {"sparse": ("RL (sparse)", GREEN)} | {
    k: (KINDS[k].label, c) for k, c in zip(PAYING, (BLUE, ORANGE, *PALETTE))
}
#: Where committed copies of experiment results live; each run folder as reports/agents/<ds>/<reward>.
EXPERIMENTS = Path("reports/experiments")
FIGURE10 = EXPERIMENTS / "checkpoint_every_8"
UNSEEN = "unseen_mazes"  # the experiments of the section "Beyond the paper: unseen mazes": folders unseen_mazes*
FIGURE10_COMMAND = "dvc exp run -S checkpoint_every=8"
#: Committed paper-budget agent runs (folders of EXPERIMENTS) and what they were made with.
PAPER_BUDGET_RUNS = {
    "paper_budget": "the encoders and policy network of their day (the TDC at a constant 1e-4, the plain-ELBO VAE)",
    "paper_budget_today": "today's default encoders and policy network",
}
#: Committed grids over seeds (folders of EXPERIMENTS, a run folder each with its run.json), by budget.
SEED_GRIDS = {"default": "default_2m_seeds", "paper": "paper_budget_seeds"}


def load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def fmt(v, pct: bool = False, digits: int = 3) -> str:
    if v is None:
        return "–"
    if pct:
        return f"{100 * v:.1f} %"
    return f"{v:,.{digits}g}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)


def table(headers: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def grid_name(size: int) -> str:
    return f"{size}×{size}"


# ---------------------------------------------------------------- sections


TDC_HEADERS = ["dataset", "TDC test", "within maze", "cross maze", "oracle (all / cross)", "paper", "epochs × pairs"]
#: Committed TDC runs at longer budgets than the default (reports/experiments/<folder>/<dataset>/tdc/).
LONG_TDC_RUNS = {
    "tdc_paper_budget": "the paper's budget (15 epochs of all 500 000 pairs, full validation), one-cycle at 1e-3, "
    "no augmentation",
    "tdc_long_budget": "15 epochs of 100 000 pairs, one-cycle at 1e-3, no augmentation",
    "tdc_paper_budget_augmented": "the paper's budget, today's default recipe (one-cycle at 1e-3, augmented)",
}


def tdc_row(name: str, ds, metrics: dict | None, pairs: dict | None) -> list:
    """A row of Table 1: one TDC's test figures beside the pairs stage's oracle and the paper."""
    paper = TABLE1.get((ds.grid_size, ds.mazes))
    if metrics is None:
        return [name, "not built", "", "", "", fmt(paper, True), ""]
    t, o = metrics["test"], (pairs or {}).get("test", {}).get("oracle_accuracy", {})
    budget = f"{metrics['epochs_run']} × {metrics['train_pairs_seen'] // max(metrics['epochs_run'], 1):,}"
    return [f"{grid_name(ds.grid_size)} ×{ds.mazes:,}", fmt(t["accuracy"], True), fmt(t["within_maze"], True),
            fmt(t["cross_maze"], True), f"{fmt(o.get('all'), True)} / {fmt(o.get('cross_maze'), True)}",
            fmt(paper, True), budget]  # fmt: skip


def table1(params: Params, root: Path) -> tuple[str, dict]:
    rows, summary = [], {}
    pairs = {name: load(DatasetPaths(name, root).pairs_report) for name in params.datasets}
    for name, ds in params.datasets.items():
        m = load(DatasetPaths(name, root).encoder_reports("tdc") / "metrics.json")
        rows.append(tdc_row(name, ds, m, pairs[name]))
        if m is not None:
            summary[name] = m["test"]["accuracy"]
    text = table(TDC_HEADERS, rows)
    for folder, made in LONG_TDC_RUNS.items():
        long_rows = [
            tdc_row(name, ds, m, pairs[name])
            for name, ds in params.datasets.items()
            if (m := load(root / EXPERIMENTS / folder / name / "tdc" / "metrics.json"))
        ]
        if long_rows:
            text += f"\n\nAt {made} (`{EXPERIMENTS}/{folder}/`):\n\n" + table(TDC_HEADERS, long_rows)
    return text, summary


def vae_table(params: Params, root: Path) -> str:
    rows = []
    for name, ds in params.datasets.items():
        m = load(DatasetPaths(name, root).encoder_reports("vae") / "metrics.json")
        if m is None:
            rows.append([name, "not built", "", "", ""])
            continue
        t = m["test"]
        rows.append([f"{grid_name(ds.grid_size)} ×{ds.mazes:,}", fmt(t["neg_elbo"]), fmt(t["kl"]),
                     fmt(t["cell_accuracy"], True), fmt(t["agent_accuracy"], True)])  # fmt: skip
    return table(["dataset", "test −ELBO", "KL", "cells decoded", "agent decoded"], rows)


def figure7(params: Params, root: Path, out: Path) -> str:
    """Accuracy and loss per epoch, train and val, of each 16×16 TDC: a panel per dataset and figure."""
    panels = []
    for name, ds in params.datasets.items():
        rows = read_tsv(DatasetPaths(name, root).encoder_reports("tdc") / "curves.tsv")
        if ds.grid_size != 16 or not rows:
            continue
        for metric, col in (("accuracy", "acc"), ("loss", "loss")):
            lines = [Series([(r["epoch"], r[f"{split}_{col}"]) for r in rows], color, label=split)
                     for split, color in (("train", BLUE), ("val", ORANGE))]  # fmt: skip
            paper = TABLE1.get((16, ds.mazes)) if metric == "accuracy" else None
            references = (Reference(paper, f"the paper's test accuracy: {paper:.0%}"),) if paper else ()
            panels.append(Panel(f"{name} {metric}", lines, references))
    if not panels:
        return "_No 16×16 TDC was trained._"
    line_panels(out / "figure7_tdc_training.png", "Figure 7: 16x16 TDC training", panels, "epoch")
    return f"![Figure 7](report/figure7_tdc_training.png)\n\nThe paper: {FIGURE7}."


#: Table 2's ρ_emb as we compute it, each pair set and ground truth: (label, pair set, correlation).
RHO_SETS = (
    ("pair task, vs b − a", "pair_task", "pearson_dt"),
    ("pair task's same-maze pairs, vs BFS", "pair_task", "pearson_bfs"),
    ("one maze, any difference, vs BFS", "within_maze", "pearson_bfs"),
)
CENTRED = "_centred"  # analysis.py's suffix: the representation less its mean (the paper's code centres φ)


def table2(params: Params, root: Path) -> tuple[str, dict]:
    """Table 2: k and ρ of the TDC (as it is / centred) on each pair set, ρ of the raw frames and the
    VAE, the paper's; then which of our ρ_emb the paper's is nearest, from these numbers."""
    rows, summary, nearest = [], {}, []
    both = lambda figures, kind, key: f"{fmt(figures[kind][key])} / {fmt(figures[kind + CENTRED][key])}"  # noqa: E731
    for name, ds in params.datasets.items():
        m, paper = load(DatasetPaths(name, root).analysis_reports / "metrics.json"), TABLE2[ds.grid_size]
        theirs = f"{paper['k']} / {paper['rho_emb']} / {paper['rho_raw']}"
        if m is None:
            rows.append([name, "not built", *[""] * (len(RHO_SETS) + 2), theirs])
            continue
        t = m["test"]
        if "tdc" + CENTRED not in t["k"]:  # an analysis of before the centred representations
            rows.append([name, "stale: rerun `dvc repro analysis`", *[""] * (len(RHO_SETS) + 2), theirs])
            continue
        rho = t["rho"]
        summary[name] = rho["pair_task"]["tdc"]["pearson_dt"]
        ours = {(label, c): rho[pair_set]["tdc" + c][key] for label, pair_set, key in RHO_SETS for c in ("", CENTRED)}
        (label, c), v = min(
            ((lc, v) for lc, v in ours.items() if v is not None), key=lambda x: abs(x[1] - paper["rho_emb"])
        )
        nearest.append(f"{name}: {label}{', centred' if c else ''} ({fmt(v)} against {paper['rho_emb']})")
        rows.append([f"{grid_name(ds.grid_size)} ×{ds.mazes:,}", both(t["k"], "tdc", "cosine"),
                     *(both(rho[pair_set], "tdc", key) for _, pair_set, key in RHO_SETS),
                     both(rho["pair_task"], "raw", "pearson_dt"), both(rho["pair_task"], "vae", "pearson_dt"),
                     theirs])  # fmt: skip
    headers = ["dataset", "k (TDC, cosine)", *(f"ρ_emb: {label}" for label, _, _ in RHO_SETS),
               "ρ_raw: pair task", "ρ_VAE: pair task", "paper k / ρ_emb / ρ_raw"]  # fmt: skip
    text = (
        "Each cell: as the embedding is / centred (less its mean over the test mazes' frames, as the paper's "
        "public embedding network mean-centres and L2-normalises φ before its cosine). ρ is Pearson's, of "
        "the cosine distance with the time difference b − a or with the expert's BFS distance.\n\n"
        + table(headers, rows)
    )
    if nearest:
        text += "\n\nThe paper's ρ_emb is nearest to our " + "; ".join(nearest) + "."
    return text, summary


def agent_runs(folder_of, datasets: list[str]) -> dict[str, dict[str, tuple[dict | None, list | None]]]:
    """(metrics, curves) of each dataset's runs, by reward; `folder_of(dataset, reward)` → its folder."""
    return {
        ds: {r: (load(folder_of(ds, r) / "metrics.json"), read_tsv(folder_of(ds, r) / "curves.tsv")) for r in REWARDS}
        for ds in datasets
    }


def paper_value(said: str | None) -> float | None:
    """A value read off a paper figure ("~80") as a number; None for a bound ("<10") or none."""
    return float(said[1:]) if said and said.startswith("~") and said[1:].isdigit() else None


def agent_figure(path: Path, title: str, curves: dict[str, list[tuple]], label: str, paper: dict) -> bool:
    """One of Figures 8-11: each reward's curve, (timesteps, value) points of one run or (timesteps, mean,
    low, high) over seeds (their range shaded), the paper's values (`paper`: reward → what it says) dashed."""
    lines = [
        Series([p[:2] for p in points], color, band=[(p[0], *p[2:]) for p in points if len(p) == 4], label=name)
        for reward, (name, color) in REWARDS.items()
        if (points := curves.get(reward))
    ]
    lines = [s for s in lines if max(y for _, y in s.points) >= 0]  # −1: none (sparse: no checkpoint)
    if not lines:
        return False  # nothing to draw: no run has the figure (e.g. no maze solved)
    references = tuple(
        Reference(y, f"the paper's {name.split(' (')[0]}: {paper[reward]}", color)
        for reward, (name, color) in REWARDS.items()
        if (y := paper_value(paper.get(reward))) is not None
    )
    line_panels(path, title, [Panel(label, lines, references)], "timesteps")
    return True


def agent_table(params: Params, runs: dict, every: int) -> str:
    rows = []
    for ds_name, by_reward in runs.items():
        ds = params.datasets[ds_name]
        for reward, (m, _) in by_reward.items():
            paper = AGENTS.get((ds.grid_size, every, reward)) or {}
            if m is None:
                rows.append([ds_name, reward, "not run", "", "", "", "", ""])
                continue
            f, b = m["final"], m["best"]
            ckpt = "–" if reward == "sparse" else f"{fmt(f['max_checkpoint'])} (best {fmt(b['max_checkpoint'])})"
            rows.append([ds_name, REWARDS[reward][0], fmt(m["timesteps"]), fmt(f["mean_steps_per_maze"]),
                         fmt(m["expert_steps_per_maze"]["first_mazes"]), paper.get("mean_steps_per_maze", "–"), ckpt,
                         paper.get("max_checkpoint", "–")])  # fmt: skip
    headers = ["dataset", "reward", "timesteps", "steps per solved maze", "expert", "paper",
               "max checkpoint", "paper"]  # fmt: skip
    return table(headers, rows)


def agent_datasets(params: Params, grids=(8, 16)) -> list[str]:
    """The datasets the agent stages train on, of these grid sizes."""
    return [d for d in params.agent.datasets if d in params.datasets and params.datasets[d].grid_size in grids]


def stale_runs(runs: dict, agent: AgentParams) -> str:
    """A sentence when the pipeline's agent runs (`agent_runs`) were trained for another budget than
    params.yaml's (a default changed since `dvc repro` made them); "" otherwise."""
    steps = sorted({m["timesteps"] for by_reward in runs.values() for m, _ in by_reward.values() if m})
    rollout = agent.n_envs * agent.n_steps  # PPO stops at the end of the rollout that passes the budget
    if all(agent.total_timesteps <= s < agent.total_timesteps + rollout for s in steps):
        return ""
    return (
        f" **The committed runs below were trained for {', '.join(f'{s:,}' for s in steps)} steps: they "
        "predate params.yaml's agent defaults, and `dvc repro` reruns them.**"
    )


def agents_section(params: Params, out: Path, runs: dict, every: int, tag: str) -> str:
    """Figures 8, 9, 11 (and 10 for checkpoints every 8) and the table, for one set of runs (`agent_runs`)."""

    def curves_of(ds_name: str, column: str) -> dict[str, list[tuple]]:
        return {r: [(row["timesteps"], row[column]) for row in curves if row[column] is not None]
                for r, (_, curves) in runs[ds_name].items() if curves}  # fmt: skip

    figures = agent_figures(params, out, list(runs), curves_of, every, tag)
    return "\n\n".join(filter(None, [agent_table(params, runs, every), figures]))


def variant_curves(curves: dict[tuple, list[tuple]], dataset: str, variant: str) -> dict[str, list[tuple]]:
    """reward → curve of one dataset's `variant` in `curve_over_seeds`' output; a grid whose sparse runs have
    no such variant (the goal options do not touch them) gets its sparse runs of another, but only beside an
    embedding run of the variant (alone they would pass for the variant's)."""
    ours = {key[1]: points for key, points in curves.items() if key[0] == dataset and key[2] == variant}
    sparse = [points for key, points in curves.items() if key[:2] == (dataset, "sparse")]
    if not ours or "sparse" in ours or not sparse:
        return ours
    return {**ours, "sparse": sparse[0]}


def seeds_section(params: Params, root: Path, out: Path, name: str) -> str:
    """Figures 8, 9 and 11 of the committed seed grid `reports/experiments/<name>/` (checkpoints every 4):
    each reward's mean over its seeds, their range shaded, one set of figures per variant of the embedding
    rewards (the sparse runs, which no embedding option changes, in each); "" when it holds nothing to draw."""
    experiment = root / EXPERIMENTS / name
    by_column = {c: curve_over_seeds(experiment, c) for c in ("mean_steps_per_maze", "max_checkpoint")}
    variants = sorted({key[2] for curves in by_column.values() for key in curves if key[1] != "sparse"})
    single = len(variants) == 1  # drawn and named as before variants: no variant in the file names
    parts = []
    for variant in variants:
        curves_of = lambda ds_name, column, v=variant: variant_curves(by_column[column], ds_name, v)  # noqa: E731
        if figures := agent_figures(params, out, agent_datasets(params), curves_of, 4,
                                    name if single else f"{name}_{variant}"):  # fmt: skip
            parts.append(figures if single else f"Variant `{variant}`:\n\n{figures}")
    if not parts:  # the grid is not committed, or none of its runs has a curve yet
        return ""
    return (f"Over seeds, `{experiment.relative_to(root)}` (the mean, the range over seeds shaded; its runs table "
            "is under Experiments below, its README says how the runs were made):\n\n"
            + "\n\n".join(parts))  # fmt: skip


def agent_figures(params: Params, out: Path, datasets: list[str], curves_of, every: int, tag: str) -> str:
    """Figures 8, 9, 11 (10 for checkpoints every 8) of each dataset; `curves_of(dataset, column)` → reward →
    its curve (`agent_figure`)."""
    parts = []
    for ds_name in datasets:
        size = params.datasets[ds_name].grid_size
        figure = {8: "8", 16: "9" if every == 4 else "10"}[size]
        name = f"{tag}_{ds_name}"
        title = f"{ds_name}, checkpoints every {every}"
        paper = {r: AGENTS.get((size, every, r), {}) for r in REWARDS}
        steps = {r: p.get("mean_steps_per_maze") for r, p in paper.items()}
        if agent_figure(out / f"{name}_steps.png", f"Figure {figure}: {title}",
                        curves_of(ds_name, "mean_steps_per_maze"), "mean steps per solved maze", steps):  # fmt: skip
            parts.append(f"![Figure {figure}, {title}](report/{name}_steps.png)")
        checkpoints = {r: p.get("max_checkpoint") for r, p in paper.items()}
        if every == 4 and agent_figure(out / f"{name}_checkpoint.png", f"Figure 11: {title}",
                                       curves_of(ds_name, "max_checkpoint"), "max checkpoint crossed",
                                       checkpoints):  # fmt: skip
            parts.append(f"![Figure 11, {title}](report/{name}_checkpoint.png)")
    return "\n\n".join(parts)


def figure10(params: Params, root: Path, out: Path) -> str:
    source = load(root / FIGURE10 / "source.json")
    if source is None:
        return (f"**Not run yet.** Figure 10 needs the agents trained with checkpoints every 8 frames: "
                f"`{FIGURE10_COMMAND}`, then copy `reports/agents/` of that experiment to `{FIGURE10}/` with a "
                "`source.json` saying which experiment it was.")  # fmt: skip
    runs = agent_runs(lambda ds, r: root / FIGURE10 / ds / r, agent_datasets(params, grids=(16,)))
    text = agents_section(params, out, runs, 8, "figure10")
    said = f"`{source.get('experiment')}` (`{source.get('command')}`; {source.get('note', '')})"
    return f"From experiment {said}.\n\n{text}"


def evaluation(params: Params, root: Path) -> tuple[str, dict]:
    rows, summary = [], {}
    for ds_name in params.agent.datasets:
        for reward in REWARDS:
            m = load(DatasetPaths(ds_name, root).eval_reports(reward) / "metrics.json")
            if m is None:
                rows.append([ds_name, reward, "not run"] + [""] * 5)
                continue
            tr, ho, hs = (m[c]["deterministic"] for c in ("train", "heldout", "heldout_sequence"))
            sampled = m["heldout"].get("sampled", {}).get("solved_fraction") or {}
            summary.setdefault(ds_name, {})[reward] = ho["solved_fraction"]
            rows.append([ds_name, REWARDS[reward][0], fmt(tr["mazes_solved"]), fmt(tr["max_checkpoint"]),
                         fmt(tr["steps_ratio_to_expert"]), fmt(ho["solved_fraction"], True),
                         f"{fmt(sampled.get('mean'), True)} ± {fmt(sampled.get('std'), True)}",
                         fmt(hs["mazes_solved"])])  # fmt: skip
    headers = ["dataset", "reward", "train: mazes solved", "max checkpoint", "steps / expert",
               "held-out solved", "held-out solved, sampled", "held-out sequence: mazes"]  # fmt: skip
    return table(headers, rows), summary


def agent_summary(runs: dict) -> dict:
    """dataset → reward → the best max checkpoint and the final steps per solved maze."""
    out = {}
    for ds, by_reward in runs.items():
        for r, (m, _) in by_reward.items():
            if m is not None:
                best = m["best"]["max_checkpoint"] if r != "sparse" else None  # no checkpoint pays
                final = m["final"]["mean_steps_per_maze"]
                out.setdefault(ds, {})[r] = {"max_checkpoint": best, "steps_per_maze": final}
    return out


def cross_maze_accuracies(params: Params, root: Path) -> tuple[list[float], list[float]]:
    """Test accuracy on pairs that straddle two mazes (where a test split has any): of the pairs stage's
    oracle rule, and of every TDC the report shows (the default's and the committed longer runs')."""
    oracle, trained = [], []
    for name in params.datasets:
        pairs = load(DatasetPaths(name, root).pairs_report) or {}
        if (v := pairs.get("test", {}).get("oracle_accuracy", {}).get("cross_maze")) is not None:
            oracle.append(v)
        longer = [root / EXPERIMENTS / folder / name / "tdc" / "metrics.json" for folder in LONG_TDC_RUNS]
        for path in [DatasetPaths(name, root).encoder_reports("tdc") / "metrics.json", *longer]:
            if (m := load(path)) is not None and m["test"]["cross_maze"] is not None:
                trained.append(m["test"]["cross_maze"])
    return oracle, trained


def span(values: list[float]) -> str:
    """Shares as a range: "52–68 %" (one value: "57 %")."""
    lo, hi = round(100 * min(values)), round(100 * max(values))
    return f"{lo} %" if lo == hi else f"{lo}–{hi} %"


def share_of_paper_budget(params: Params) -> str:
    """The default TDC budget (pairs seen, summed over the datasets) as a share of the paper's."""
    seen = []
    for name in params.datasets:
        tdc = params.tdc_for(name)
        seen.append(tdc.epochs * (tdc.epoch_size or params.pairs.sizes.train))
    return f"{sum(seen) / (len(seen) * BUDGET['encoder_epochs'] * BUDGET['train_pairs']):.0%}"


def separation_reading(params: Params, root: Path) -> list[str]:
    """Whether τ pays a checkpoint's exact state alone, from each analysis's closest two states of a maze."""
    tau, seen = params.task.tau, []
    for name in params.datasets:
        sep = (load(DatasetPaths(name, root).analysis_reports / "metrics.json") or {}).get("state_separation")
        if sep:
            seen.append((name, {kind: sep[kind]["closest_states"] for kind in KINDS}))
    if not seen:
        return []
    apart = ", ".join(f"{name} " + ", ".join(f"{k.upper()} {fmt(v)}" for k, v in c.items()) for name, c in seen)
    if all(v > tau for _, c in seen for v in c.values()):
        return [
            f"- With τ = {tau:g} a checkpoint pays only in its exact state under either encoder: the closest two "
            f"different states of a test maze are far more than τ apart in each embedding ({apart}). So the TDC "
            "and the VAE differ in what the policy's goal input tells it, not in the reward: a VAE that places "
            "the agent (`vae.agent_weight`) is a far stronger baseline than one whose latent ignores it."
        ]
    return [f"- With τ = {tau:g} a checkpoint can pay in a state other than its own: an encoder puts two different "
            f"states of a test maze within τ of each other (the closest: {apart})."]  # fmt: skip


def reading(summary: dict, budget: dict[str, dict], params: Params, root: Path) -> str:
    """A short reading of where we agree with the paper and why we differ, from the numbers (`budget`:
    the paper-budget runs' agent summaries, by what they were made with)."""
    t1, t2, out = summary["tdc_test_accuracy"], summary["rho_emb"], []
    paper1 = {n: TABLE1.get((params.datasets[n].grid_size, params.datasets[n].mazes)) for n in t1}
    above = [n for n, v in t1.items() if paper1[n] is not None and v >= paper1[n]]
    oracle, trained = cross_maze_accuracies(params, root)
    split = (
        "Our test pairs come from mazes never trained on (`pairs.split: maze`); the paper drew all pairs from one "
        "video. "
        if params.pairs.split == "maze"
        else ""
    )
    straddle = (
        f"Within a maze the oracle column is exact; a pair straddling two mazes is hard (the oracle's rule gets "
        f"{span(oracle)}, our TDCs {span(trained)}), so the cross-maze pairs hold the "
        "total down. "
        if oracle and trained
        else ""
    )
    out.append(
        f"- **Table 1.** Our TDC reaches the paper's accuracy on {len(above)} of {len(t1)} datasets"
        f"{' (' + ', '.join(above) + ')' if above else ''}. {split}{straddle}The default budget is "
        f"{share_of_paper_budget(params)} of the paper's {BUDGET['encoder_epochs']} epochs of "
        f"{BUDGET['train_pairs']:,} pairs."
    )
    if t2:
        near = [n for n, v in t2.items() if abs(v - TABLE2[params.datasets[n].grid_size]["rho_emb"]) < 0.05]
        out.append(
            f"- **Table 2.** ρ_emb is within 0.05 of the paper's on {len(near)} of {len(t2)} datasets. Euclidean "
            "distance always satisfies the triangle inequality (k = 1); the cosine k is the paper's."
        )
    for label, agents in {"default budget": summary["agents"], **budget}.items():
        said = []
        for ds, by in agents.items():
            if "tdc" not in by or "vae" not in by:
                continue
            ours = {r: by[r]["max_checkpoint"] if by[r]["max_checkpoint"] is not None else -1 for r in ("tdc", "vae")}
            theirs = paper_checkpoints(params, ds)
            ahead = "ahead of" if ours["tdc"] > ours["vae"] else "not ahead of"
            said.append(f"{ds}: TDC to checkpoint {ours['tdc']}, {ahead} the VAE's {ours['vae']} "
                        f"(the paper: {theirs['tdc']} and {theirs['vae']})")  # fmt: skip
        if said:
            out.append(f"- **Agents, {label}.** " + "; ".join(said) + ".")
    for budget_name, grid in SEED_GRIDS.items():
        if (runs := root / EXPERIMENTS / grid / "runs.tsv").exists():
            out += seed_grid_reading(read_runs(runs), {"paper": "paper's"}.get(budget_name, budget_name) + " budget",
                                     params)  # fmt: skip
    if params.task.tau_fraction is None:
        out += separation_reading(params, root)
    if params.demos.random_prefix == 0:
        out.append(
            "- Our expert is BFS-optimal (`demos.random_prefix: 0`; the paper's code walked 10 random steps first), "
            'so "steps per maze" has the expert\'s length as its floor, printed beside it, and a maze takes more '
            "checkpoints than in the paper's video."
        )
    rates = [v for by in summary["heldout_solved"].values() for r, v in by.items() if r != "sparse"]
    if rates:
        verdict = (
            "they have learnt their training sequence, not to follow checkpoints in general"
            if max(rates) < 0.2 else "checkpoints of a maze never seen guide them, in part"
        )  # fmt: skip
        out.append(
            "- **Held-out mazes** are the paper's proposed, untested generalisation: the agent plays test-split "
            "mazes, conditioned on checkpoints it never saw. Our embedding agents solve at most "
            f"{fmt(max(rates), True)} of them with deterministic actions: {verdict}."
        )
    return "\n".join(out)


def paper_checkpoints(params: Params, dataset: str) -> dict[str, str | None]:
    """The paper's max checkpoint of the TDC and the VAE agents on this dataset's grid (checkpoints every 4)."""
    return {r: AGENTS.get((params.datasets[dataset].grid_size, 4, r), {}).get("max_checkpoint") for r in ("tdc", "vae")}


def seeds(n: int) -> str:
    return f"{n} seed" + ("" if n == 1 else "s")


def seed_grid_reading(rows: list[dict], label: str, params: Params) -> list[str]:
    """One line per variant of a seed grid's runs table: per dataset, the TDC's and the VAE's mean best max
    checkpoint over seeds and in how many of the seeds both ran the TDC is ahead (level at the best: there
    sooner, `timesteps_to_best`)."""
    best: dict[tuple, dict[int, int]] = {}
    sooner: dict[tuple, dict[int, int]] = {}  # the same keys → when the best was first reached
    for r in rows:
        if r.get("max_checkpoint_best") is not None:
            key = (r["variant"], r["dataset"], r["reward"])
            best.setdefault(key, {})[r["seed"]] = r["max_checkpoint_best"]
            sooner.setdefault(key, {})[r["seed"]] = r.get("timesteps_to_best")
    blind = {r["variant"] for r in rows if r.get("goal_input") == "none"}  # controls: the goal is no input
    lines = []
    for variant in sorted({v for v, _, reward in best if reward == "tdc"}):
        said = []
        for ds in sorted({d for v, d, _ in best if v == variant}):
            tdc, vae = best.get((variant, ds, "tdc"), {}), best.get((variant, ds, "vae"), {})
            if not tdc:
                continue
            theirs = paper_checkpoints(params, ds)
            text = f"{ds}: TDC {statistics.mean(tdc.values()):.1f} over {seeds(len(tdc))} (the paper: {theirs['tdc']})"
            if vae:
                paired = [k for k in tdc if k in vae]
                ahead = sum(tdc[k] > vae[k] for k in paired)
                level = [k for k in paired if tdc[k] == vae[k]]
                t_tdc, t_vae = sooner[(variant, ds, "tdc")], sooner[(variant, ds, "vae")]
                first = sum(t_tdc[k] is not None and t_vae[k] is not None and t_tdc[k] < t_vae[k] for k in level)
                text += (f", VAE {statistics.mean(vae.values()):.1f} over {seeds(len(vae))} (the paper: "
                         f"{theirs['vae']}); the TDC ahead in {ahead} of the {seeds(len(paired))} "
                         "both ran")  # fmt: skip
                if level:
                    text += f", level in {len(level)} (the TDC there sooner in {first})"
            said.append(text)
        if said:
            control = (" The policy does not see the checkpoint embedding: the encoder only pays the reward"
                       " (a control for the goal input)." if variant in blind else "")  # fmt: skip
            lines.append(f"- **Agents, {label}, over seeds, variant `{variant}`** (best max checkpoint, mean). "
                         + "; ".join(said) + "." + control)  # fmt: skip
    return lines


def experiment_tables(root: Path) -> str:
    """Every committed experiment's runs.tsv (stages/runs.py) as mean ± std over its seeds, but the
    unseen-maze ones (their own section, `unseen_mazes`)."""
    parts = []
    for path in sorted((root / EXPERIMENTS).glob("*/runs.tsv")):
        if path.parent.name.startswith(UNSEEN):
            continue
        name = path.parent.relative_to(root)
        parts.append(f"`{name}/runs.tsv` (one row per run; its README says how they were made):\n\n" + runs_table(path))
    return "\n\n".join(parts) or "_None committed._"


def runs_table(path: Path) -> str:
    """One runs.tsv as a table: a row per (dataset, reward, variant), mean ± std over its runs."""
    rows = read_runs(path)
    columns = {
        "best max checkpoint": "max_checkpoint_best", "final max checkpoint": "max_checkpoint_final",
        "max checkpoint from maze 0 (evaluated)": "train_max_checkpoint",
        "the same, sampled": "train_max_checkpoint_sampled",
        "steps per solved maze (final)": "steps_per_maze_final", "expert": "expert_steps_per_maze",
        "train mazes solved": "train_mazes_solved", "held-out solved": "heldout_solved",
        "held-out solved, sampled": "heldout_solved_sampled", "held-out steps / expert's": "heldout_steps_ratio",
        "steps/s": "steps_per_second",
    }  # fmt: skip
    stats = {c: summarise(rows, c) for c in columns.values()}
    keys = sorted({(r["dataset"], r["reward"], r["variant"]) for r in rows})
    seen = {(r["dataset"], r["reward"], r["variant"]) for r in rows if r.get("heldout_in_training")}

    def cell(column, key):
        if key not in stats[column]:
            return "–"
        mean, std, n = stats[column][key]
        if column in ("heldout_solved", "heldout_solved_sampled"):
            return f"{100 * mean:.0f} %" + (f" ± {100 * std:.0f}" if n > 1 else "") + (" †" if key in seen else "")
        num = lambda v: f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"  # noqa: E731
        return num(mean) + (f" ± {num(std)}" if n > 1 else "")

    runs = summarise(rows, "timesteps")
    body = [[*k, runs[k][2], *(cell(c, k) for c in columns.values())] for k in keys]
    note = (
        "\n\n† The training episodes of one or more of these runs entered the held-out mazes (the paper's "
        "task trains on the whole video, test split included): for them those mazes are not unseen."
    )
    return table(["dataset", "reward", "variant", "runs", *columns], body) + (note if seen else "")


def unseen_mazes(root: Path, out: Path) -> str:
    """Each `reports/experiments/unseen_mazes*` experiment: its runs table, the held-out share against
    timesteps (mean over seeds, their range shaded), and the GIF of its best run on held-out mazes."""
    parts = []
    for path in sorted((root / EXPERIMENTS).glob(f"{UNSEEN}*/runs.tsv")):
        experiment = path.parent
        name = experiment.name
        parts.append(
            f"`{experiment.relative_to(root)}` (its README says how the runs were made):\n\n" + runs_table(path)
        )
        panels, kinds = [], (("most likely", "heldout_solved"), ("sampled", "heldout_solved_sampled"))
        curves = {label: curve_over_seeds(experiment, column) for label, column in kinds}
        # One colour per run kind in both panels, named in the legend of the last panel it is drawn in.
        keys = sorted({key for by_key in curves.values() for key in by_key})
        colour = dict(zip(keys, palette(len(keys))))
        last = {key: label for label, _ in kinds for key in curves[label]}
        for label, _ in kinds:
            lines = [
                Series([(t, m) for t, m, _, _ in curves[label][key]], colour[key],
                       band=[(t, lo, hi) for t, _, lo, hi in curves[label][key]],
                       label=f"{key[0]} {key[1]} {key[2]}" if last[key] == label else "")
                for key in keys if key in curves[label]
            ]  # fmt: skip
            if lines:
                panels.append((f"held-out solved\n({label} actions)", lines))
        if panels:
            line_panels(out / f"{name}_heldout.png", f"{name}: held-out mazes solved during training", panels,
                        "timesteps")  # fmt: skip
            parts.append(f"![{name}: held-out mazes solved against timesteps](report/{name}_heldout.png)")
        for dataset, by_key in heldout_by_length(experiment).items():
            quartiles = next(iter(by_key.values()))
            heads = [f"{lo}–{hi} actions ({n})" for lo, hi, _, n in quartiles]
            body = [[*key, *(f"{s:.3g}" for _, _, s, _ in q)] for key, q in by_key.items()]
            parts.append(f"{dataset}: held-out mazes solved (most likely actions, mean over seeds) by quartile "
                         "of the expert's length (its actions; mazes in each):\n\n"
                         + table(["dataset", "reward", "variant", *heads], body))  # fmt: skip
        rows = [r for r in read_runs(path) if r.get("heldout_solved") is not None]
        for dataset in sorted({r["dataset"] for r in rows}):  # each grid's best run, so that 16×16 shows too
            best = max(
                (r for r in rows if r["dataset"] == dataset),  # ties: the fewest steps, then the first seed
                key=lambda r: (r["heldout_solved"], -(r.get("heldout_steps_ratio") or float("inf")), -r["seed"]),
            )
            folders = [p.parent for p in sorted(experiment.rglob("run.json"))
                       if all(load(p).get(k) == best[k] for k in ("dataset", "reward", "variant", "seed"))]  # fmt: skip
            gif = folders[0] / "eval/agent.gif" if folders else None
            if gif is not None and gif.exists() and best["heldout_solved"] > 0:  # a run that solves none shows nothing
                parts.append(
                    f"The best {dataset} run ({best['reward']} {best['variant']}, seed {best['seed']}: "
                    f"{fmt(best['heldout_solved'], True)} of held-out mazes) on its first training and held-out "
                    f"mazes: [`{gif.relative_to(root)}`]({gif.relative_to(root / 'reports')})."
                )
    return "\n\n".join(parts) or f"_Not run: no `{EXPERIMENTS / UNSEEN}*` experiment committed._"


def run_report(params: Params, root: Path = Path("."), out_md: Path | None = None) -> dict:
    """Write reports/report.md, its figures and reports/summary.json; returns the summary."""
    root = Path(root)
    out_md = out_md or root / "reports/report.md"
    fig_dir = out_md.parent / "report"
    fig_dir.mkdir(parents=True, exist_ok=True)
    t1_text, t1 = table1(params, root)
    t2_text, t2 = table2(params, root)
    eval_text, heldout = evaluation(params, root)
    datasets = agent_datasets(params)
    runs = agent_runs(lambda ds, r: DatasetPaths(ds, root).agent_reports(r), datasets)
    default = "\n\n".join(filter(None, [agents_section(params, fig_dir, runs, params.checkpoint_every, "agents"),
                                         seeds_section(params, root, fig_dir, SEED_GRIDS["default"])]))  # fmt: skip
    budget_text, budget_summaries = [], {}
    for folder, made in PAPER_BUDGET_RUNS.items():
        where = root / EXPERIMENTS / folder
        if not where.exists():
            continue
        budget = agent_runs(lambda ds, r, where=where: where / ds / r, datasets)
        budget_text.append(f"Committed runs in `{where.relative_to(root)}`, made with {made} (its README says "
                           "how).\n\n" + agents_section(params, fig_dir, budget, 4, folder))  # fmt: skip
        budget_summaries[f"paper's budget, {made}"] = agent_summary(budget)
    if seeds := seeds_section(params, root, fig_dir, SEED_GRIDS["paper"]):
        budget_text.append(seeds)
    a = params.agent
    summary = {"tdc_test_accuracy": t1, "rho_emb": t2, "agents": agent_summary(runs), "heldout_solved": heldout}
    sections = [
        "# Reproduction report\n\nWritten by the `report` stage from the pipeline's outputs; every number of ours "
        "comes from this run's `params.yaml`, the paper's from `stages/paper.py`.",
        "## Table 1: TDC test accuracy\n\n" + t1_text,
        "The VAE, the baseline encoder (its embedding must place the agent for a checkpoint reward to work):\n\n"
        + vae_table(params, root),
        "## Figure 7: the 16×16 TDC's training curves\n\n" + figure7(params, root, fig_dir),
        "## Table 2: embedding distance against temporal distance (test mazes)\n\n" + t2_text,
        f"## Figures 8, 9 and 11: agents at the default budget\n\n{a.total_timesteps:,} steps a run, "
        f"checkpoints every {params.checkpoint_every}, τ = {params.task.tau:g}, time limit {params.task.time_limit}."
        + stale_runs(runs, a)
        + "\n\n"
        + default,
        "## Figure 10: 16×16, checkpoints every 8\n\n" + figure10(params, root, fig_dir),
        f"## Agents at the paper's budget ({BUDGET['agent_timesteps']:,} steps)\n\n"
        + ("\n\n".join(budget_text) or "_Not run: `dvc exp run -S agent.total_timesteps=6000000`._"),
        "## Evaluation: the trained agents rolled out\n\nDeterministic actions (held-out: also sampled, mean ± std "
        "over seeds); `train` is the training sequence from maze 0, `held-out` each test-split maze on its own.\n\n"
        + eval_text,
        "## Beyond the paper: unseen mazes\n\nAgents trained from random starts in the train split's mazes "
        "(`task.start: random`), rolled out on test-split mazes they never saw, each paid at its own expert's "
        "checkpoints (the evaluate stage's `held-out` condition).\n\n" + unseen_mazes(root, fig_dir),
        "## Experiments: runs tables (mean ± std over seeds)\n\n" + experiment_tables(root),
        "## Reading\n\n" + reading(summary, budget_summaries, params, root),
    ]
    with atomic_path(out_md) as tmp:
        tmp.write_text("\n\n".join(sections) + "\n")
    write_json(out_md.parent / "summary.json", summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args(argv)
    summary = run_report(load_params(args.params))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    run_cli(main)
