"""Queued DVC experiments (`dvc exp run --queue`) as run folders of one committed experiment.

Each experiment's agent runs (every dataset of its `agent.datasets` × every reward it trained)
become `<out>/<dataset>/<reward>/<variant>_seed<agent.seed>/`, the run folder `stages/runs.py`
reads: `run.json` (dataset, reward, variant, seed, the encoder's md5, the experiment's name and
commit), `agent/` and `eval/` (the stages' reports at that commit), `model.zip` (from DVC's cache);
each encoder once, `<out>/encoders/<dataset>/<reward>.safetensors`.
Then `runs.tsv` and the comparison figures are written. A run whose agent or evaluate stage is stale in
the experiment (its dvc.lock entry holds other params than the experiment's params.yaml: an experiment
that ran some stages alone, `dvc exp run ... evaluate@maze16_10k-tdc`, keeps its parent's other runs)
is not one of its runs, and is left out.

    dvc exp run --queue -S agent.seed=1 ... ; dvc queue start --jobs 2    # the grid
    python -m stages.collect reports/experiments/default_seeds --variant default            # every experiment
    python -m stages.collect reports/experiments/default_seeds --variant default HEAD exp-a exp-b
                        # these (a git revision too: HEAD holds the committed `dvc repro` runs, seed 0)
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

from dvc.utils.serialize import parse_yaml

from stages.atomic import atomic_path
from stages.encoders.kinds import PAYING
from stages.errors import BadFileError, run_cli
from stages.params import raw_param
from stages.paths import DatasetPaths
from stages.runs import comparison_png, write_runs


def git(*args: str, binary: bool = False):
    done = subprocess.run(["git", *args], capture_output=True, check=False)
    if done.returncode:
        raise BadFileError(f"git {' '.join(args)}: {done.stderr.decode().strip()}")
    return done.stdout if binary else done.stdout.decode()


def experiments() -> dict[str, str]:
    """Every DVC experiment of the repository: name → its commit."""
    out = {}
    for line in git("for-each-ref", "--format=%(refname) %(objectname)", "refs/exps").splitlines():
        ref, sha = line.split()
        if ref.count("/") >= 4:  # refs/exps/<2>/<38>/<name>; not refs/exps/celery/... bookkeeping
            out[ref.rsplit("/", 1)[1]] = sha
    return out


def tracked_files(sha: str, folder: Path) -> list[str]:
    return git("ls-tree", "-r", "--name-only", sha, folder.as_posix()).splitlines()


def stage_names(dataset: str, reward: str) -> tuple[str, str]:
    """The DVC stages of one agent run: its agent stage and its evaluate stage."""
    if reward == "sparse":
        return f"agent_sparse@{dataset}", f"evaluate_sparse@{dataset}"
    return f"agent@{dataset}-{reward}", f"evaluate@{dataset}-{reward}"


def ran_with(lock: dict, params: dict, stage: str) -> bool:
    """Whether `stage`'s dvc.lock entry was run with `params` (params.yaml): its every recorded param the same."""
    entry = lock.get("stages", {}).get(stage)
    if entry is None:
        return False
    missing = object()  # a param the experiment's params.yaml lacks never matches
    recorded = entry.get("params", {}).get("params.yaml", {})
    return all(raw_param(params, key, missing) == value for key, value in recorded.items())


def collect_run(sha: str, name: str, dataset: str, reward: str, variant: str, seed: int, out: Path) -> Path:
    """One agent run of experiment `name` (commit `sha`) as a run folder under `out`, written beside it
    and then renamed into place."""
    import dvc.api

    paths = DatasetPaths(dataset)
    folder = out / dataset / reward / f"{variant}_seed{seed}"
    staging = folder.with_name(folder.name + ".partial")
    shutil.rmtree(staging, ignore_errors=True)
    for sub, source in (("agent", paths.agent_reports(reward)), ("eval", paths.eval_reports(reward))):
        for f in tracked_files(sha, source):
            target = staging / sub / Path(f).relative_to(source)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(git("show", f"{sha}:{f}", binary=True))
    (staging / "model.zip").write_bytes(dvc.api.read(paths.agent_model(reward).as_posix(), rev=sha, mode="rb"))
    encoder = None
    if reward != "sparse":
        weights = dvc.api.read(paths.encoder(reward).as_posix(), rev=sha, mode="rb")
        encoder = hashlib.md5(weights).hexdigest()
        keep_encoder(out / "encoders" / dataset / f"{reward}.safetensors", weights, name)
    run = {"dataset": dataset, "reward": reward, "variant": variant, "seed": seed, "encoder_md5": encoder,
           "experiment": name, "commit": sha}  # fmt: skip
    (staging / "run.json").write_text(json.dumps(run, indent=1) + "\n")
    shutil.rmtree(folder, ignore_errors=True)
    staging.rename(folder)
    return folder


def keep_encoder(path: Path, weights: bytes, name: str) -> None:
    """The folder's one copy of a run's encoder file (so that `stages.evaluate --encoder` re-evaluates its
    models without the DVC cache); BadFileError if the folder already keeps another one there."""
    if path.exists():
        if path.read_bytes() != weights:
            raise BadFileError(f"{path}: {name} was trained with another encoder than the folder's other runs; "
                               "collect it into a folder of its own")  # fmt: skip
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_bytes(weights)


def collect(out: Path, variant: str, names: list[str] | None = None) -> list[Path]:
    """The named experiments (default: all) as run folders under `out`; then its runs.tsv and figures."""
    found = experiments()
    for name in names or []:
        if name not in found:  # a git revision instead (e.g. HEAD: the committed `dvc repro` runs)?
            try:
                found[name] = git("rev-parse", "--verify", "--quiet", f"{name}^{{commit}}").strip()
            except BadFileError:
                raise BadFileError(f"{name}: neither a DVC experiment ({sorted(found)}) nor a git revision") from None
    planned, source = [], {}  # every run first: a clash stops the command before it writes anything
    for name in names or sorted(found):
        sha = found[name]
        # DVC's own YAML reader, so that values compare as DVC wrote them (1e-06 is a float in its YAML 1.2)
        params = parse_yaml(git("show", f"{sha}:params.yaml"), "params.yaml")
        lock = parse_yaml(git("show", f"{sha}:dvc.lock"), "dvc.lock")
        seed = params["agent"]["seed"]
        for dataset in params["agent"]["datasets"]:
            for reward in ("sparse", *PAYING):
                if not tracked_files(sha, DatasetPaths(dataset).agent_reports(reward)):
                    continue
                stale = [s for s in stage_names(dataset, reward) if not ran_with(lock, params, s)]
                if stale:
                    print(f"{name}: {dataset} {reward} left out: {', '.join(stale)} not run with its params")
                    continue
                key = (dataset, reward, seed)
                if key in source:
                    raise BadFileError(f"{dataset} {reward} seed {seed}: in both {source[key]} and {name}; "
                                       "one variant takes one run per seed")  # fmt: skip
                source[key] = name
                planned.append((sha, name, dataset, reward, seed))
    folders = [
        collect_run(sha, name, dataset, reward, variant, seed, out) for sha, name, dataset, reward, seed in planned
    ]
    if not folders:
        raise BadFileError(f"{out}: the experiments {names or sorted(found)} hold no agent runs")
    write_runs(out)
    comparison_png(out, out / "comparison.png")
    return folders


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="the experiment's folder, e.g. reports/experiments/default_seeds")
    parser.add_argument("--variant", required=True, help="the runs' variant name in runs.tsv, e.g. default")
    parser.add_argument("names", nargs="*", help="DVC experiments (`dvc exp show`) or git revisions; default: all exps")
    args = parser.parse_intermixed_args(argv)  # names may follow --variant, as the docstring writes them
    folders = collect(args.out, args.variant, args.names or None)
    print(f"{args.out}: {len(folders)} runs collected; {args.out / 'runs.tsv'} lists them")


if __name__ == "__main__":
    run_cli(main)
