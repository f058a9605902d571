"""The whole pipeline as its users run it, on tiny params, in a fresh git repository: `dvc repro`,
a second `dvc repro` that runs nothing, `dvc exp run -S checkpoint_every=8` rerunning only what
depends on it, `dvc metrics diff` showing the change, and `dvc push` / `dvc pull` through a local
remote restoring a deleted output byte for byte. The suite's slowest test by far: some 60 stage processes, each
a fresh Python that imports torch."""

import csv
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from tiny import ROOT, tiny_params

DATASETS = {  # the names dvc.yaml's metrics and plots list, tiny
    "maze8_1k": {"grid_size": 8, "mazes": 20, "min_rooms": 1, "max_rooms": 2, "seed": 1},
    "maze8_10k": {"grid_size": 8, "mazes": 20, "min_rooms": 1, "max_rooms": 2, "seed": 2},
    "maze16_1k": {"grid_size": 16, "mazes": 10, "min_rooms": 3, "max_rooms": 6, "seed": 3},
    "maze16_10k": {"grid_size": 16, "mazes": 10, "min_rooms": 3, "max_rooms": 6, "seed": 4},
}


def run(repo: Path, *args: str) -> subprocess.CompletedProcess:
    who = {f"GIT_{role}_{k}": v for role in ("AUTHOR", "COMMITTER") for k, v in (("NAME", "t"), ("EMAIL", "t@t"))}
    env = {**os.environ, **who, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "NUMBA_CACHE_DIR": str(repo.parent / "numba"), "DVC_NO_ANALYTICS": "1"}  # fmt: skip
    return subprocess.run(args, cwd=repo, env=env, capture_output=True, text=True)


def sh(repo: Path, *args: str) -> str:
    done = run(repo, *args)
    if done.returncode:
        pytest.fail(f"{' '.join(args)} failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return done.stdout + done.stderr


def ran(output: str) -> list[str]:
    return re.findall(r"Running stage '([^']+)'", output)


def test_the_pipeline_as_its_users_run_it(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    shutil.copytree(ROOT / "stages", repo / "stages", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("dvc.yaml", ".gitignore", ".dvcignore"):
        shutil.copy(ROOT / name, repo / name)
    (repo / "data").mkdir()
    (repo / "reports/experiments").mkdir(parents=True)
    (repo / "reports/experiments/README.md").write_text("Experiment results would go here.\n")
    (repo / "params.yaml").write_text(yaml.safe_dump(tiny_params(DATASETS), sort_keys=False))
    sh(repo, "git", "init", "-q")
    sh(repo, "dvc", "init", "-q")
    sh(repo, "git", "add", "-A")
    sh(repo, "git", "commit", "-qm", "tiny pipeline")

    first = ran(sh(repo, "dvc", "repro"))
    stages = {s.split("@")[0] for s in first}
    assert stages == {"demos", "pairs", "tdc", "vae", "analysis", "agent", "agent_sparse", "evaluate",
                      "evaluate_sparse", "report"}  # fmt: skip
    assert len(first) == 4 * 5 + 2 * 3 * 2 + 1  # per dataset 5 stages, per agent run 2, the report
    report = (repo / "reports/report.md").read_text()
    assert "not built" not in report and "| 16×16 ×10 |" in report and "stale" not in report
    assert "The paper's ρ_emb is nearest to our maze8_1k: " in report  # Table 2 from the analyses' figures
    assert ran(sh(repo, "dvc", "repro")) == []  # nothing changed, nothing runs
    sh(repo, "git", "add", "-A")
    sh(repo, "git", "commit", "-qm", "tiny results")

    # A stage that stops on a bad param keeps its last outputs (they persist), cached and uncached alike.
    outputs = [repo / "data/agents/maze8_10k/sparse/model.zip", repo / "reports/agents/maze8_10k/sparse/metrics.json"]
    before = [p.read_bytes() for p in outputs]
    good = (repo / "params.yaml").read_text()
    (repo / "params.yaml").write_text(good.replace("checkpoint_every: 4", "checkpoint_every: 0", 1))
    failed = run(repo, "dvc", "repro", "agent_sparse@maze8_10k")
    assert failed.returncode and "checkpoint_every = 0" in failed.stdout + failed.stderr
    assert [p.read_bytes() for p in outputs] == before
    (repo / "params.yaml").write_text(good)
    assert ran(sh(repo, "dvc", "repro")) == []

    exp = ran(sh(repo, "dvc", "exp", "run", "-S", "checkpoint_every=8"))
    assert {s.split("@")[0] for s in exp} == {"agent", "agent_sparse", "evaluate", "evaluate_sparse", "report"}
    assert len(exp) == 13
    diff = sh(repo, "dvc", "metrics", "diff")
    assert re.search(r"reports/agents/maze16_10k/tdc/metrics\.json\s+checkpoint_every\s+4\s+8", diff), diff
    shown = list(csv.DictReader(io.StringIO(sh(repo, "dvc", "exp", "show", "--csv"))))
    assert {r["params.yaml:checkpoint_every"] for r in shown} == {"4", "8"}  # the baseline and the experiment
    assert all(r["tdc_test_accuracy.maze16_10k"] for r in shown)  # summary.json's headline numbers

    # The experiment's runs as run folders of a committed experiment (stages/collect.py) and its runs.tsv.
    every8 = repo / "reports/experiments/every8"
    names = sh(repo, "dvc", "exp", "list", "--name-only").split()
    sh(repo, "python", "-m", "stages.collect", str(every8), "--variant", "every8", *names)  # names after the option
    rows = list(csv.DictReader(open(every8 / "runs.tsv"), delimiter="\t"))
    assert sorted((r["dataset"], r["reward"]) for r in rows) == sorted(
        (d, r) for d in ("maze8_10k", "maze16_10k") for r in ("sparse", "tdc", "vae")
    )  # fmt: skip
    run_json = json.loads((every8 / "maze16_10k/tdc/every8_seed0/run.json").read_text())
    agent = json.loads((every8 / "maze16_10k/tdc/every8_seed0/agent/metrics.json").read_text())
    assert agent["checkpoint_every"] == 8 and run_json["experiment"] in sh(repo, "dvc", "exp", "list", "--name-only")
    assert (every8 / "maze16_10k/tdc/every8_seed0/eval/metrics.json").exists()
    kept = every8 / "encoders/maze16_10k/tdc.safetensors"  # the run's encoder, once
    assert hashlib.md5(kept.read_bytes()).hexdigest() == run_json["encoder_md5"]

    # A retrained TDC reruns what reads it: analyses, the TDC agents and their rollouts, not the others.
    exp = ran(sh(repo, "dvc", "exp", "run", "-S", "tdc.seed=1"))
    assert sorted({s.split("@")[0] for s in exp}) == ["agent", "analysis", "evaluate", "report", "tdc"]
    assert {s.split("@")[1] for s in exp if s.startswith(("agent", "evaluate"))} == {"maze8_10k-tdc", "maze16_10k-tdc"}
    both = run(repo, "python", "-m", "stages.collect", str(every8), "--variant", "every8")  # two runs of seed 0
    assert both.returncode and "seed 0: in both" in both.stderr, both.stderr

    remote = tmp_path / "remote"
    sh(repo, "dvc", "remote", "add", "-d", "local", str(remote))
    sh(repo, "dvc", "push")
    frames = repo / "data/demos/maze16_10k/frames.parquet"
    before = frames.read_bytes()
    shutil.rmtree(repo / ".dvc/cache")
    frames.unlink()
    sh(repo, "dvc", "pull")
    assert frames.read_bytes() == before
