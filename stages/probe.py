"""One agent run outside DVC, straight into a run folder of `stages/runs.py`: the agent stage's function on
params.yaml with `-S key=value` overrides, then the evaluate stage and the stall readout on its model.

    python -m stages.probe maze16_10k tdc reports/experiments/plateau_probes/maze16_10k/tdc/egocentric_action \\
        -S agent.total_timesteps=2000000 -S agent.policy.view=egocentric -S task.observe_action=true

The folder gets `params.yaml` (what ran), `agent/`, `eval/`, `model.zip`, `stall.json` and `run.json` (dataset,
reward, variant: the folder's name less a `_seed<k>` tail, seed, the encoder's md5, the overrides, the commit,
the CPU). Started again with the same arguments, a killed run resumes from its `.resume/`, and a finished one
is not trained again. Probes go here; a grid of seeds belongs in `dvc exp run --queue` (README).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import re
from pathlib import Path

import yaml

from stages import evaluate
from stages.agent import stall
from stages.agent.train import run_agent
from stages.atomic import atomic_path, write_json
from stages.collect import git
from stages.errors import BadFileError, run_cli
from stages.params import ParamsError, parse_params, read_params_file
from stages.paths import DatasetPaths
from stages.runtime import cpu_has_bf16
from stages.task.rewards import REWARDS


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """Set each `a.b.c=value` (the value read as YAML, as `dvc exp run -S` does) in the params dict `raw`, in
    place; returns them as {key: value}. A section params.yaml lacks is an error here; a key it lacks is
    added, and `parse_params` refuses it unless the schema has it (`tdc_by_dataset.maze8_10k.epochs`)."""
    out = {}
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ParamsError(f"-S {item!r}: expected key=value, e.g. agent.seed=1")
        *path, last = key.split(".")
        node = raw
        for depth, part in enumerate(path):
            node = node.get(part) if isinstance(node, dict) else None
            if not isinstance(node, dict):
                raise ParamsError(f"-S {key}: params.yaml has no section {'.'.join(path[: depth + 1])}")
        node[last] = out[key] = yaml.safe_load(text)
    return out


def variant_of(folder: Path) -> str:
    """The run's variant: its folder's name less a `_seed<k>` tail (`egocentric_seed1` → `egocentric`)."""
    return re.sub(r"_seed\d+$", "", folder.name)


def commit() -> str | None:
    """The checkout's commit, with `+changes` where tracked files differ from it; None outside git."""
    try:
        sha, dirty = git("rev-parse", "--short", "HEAD"), git("status", "--porcelain", "--untracked-files=no")
    except (BadFileError, OSError):
        return None
    return sha.strip() + ("+changes" if dirty.strip() else "")


def machine(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU a run's timings come from, and whether it has bf16 units. Family and model go with the name:
    two machines both called "AMD EPYC" here ran the same agent ~3× apart."""
    model = platform.processor() or platform.machine()
    try:
        fields = [[part.strip() for part in line.split(":", 1)]
                  for line in cpuinfo.read_text().splitlines() if ":" in line]  # fmt: skip
    except OSError:
        fields = []
    names = [value for key, value in fields if key == "model name"]
    if names:
        first = dict(reversed(fields))  # the first CPU's fields
        core = f" (family {first['cpu family']}, model {first['model']})" if "cpu family" in first else ""
        model = f"{len(names)} × {names[0]}{core}"
    return f"{model}, {'bf16 units' if cpu_has_bf16() else 'no bf16 units'}"


def run_probe(dataset: str, reward: str, folder: Path, overrides: list[str], params_path: Path,
              encoder: Path | None = None) -> dict:  # fmt: skip
    """Train, evaluate and read out one run into `folder`; returns its run.json."""
    folder = Path(folder)
    raw = read_params_file(params_path)
    over = apply_overrides(raw, overrides)
    params = parse_params(raw)  # validated before anything is written
    text = yaml.safe_dump(raw, sort_keys=False)
    folder.mkdir(parents=True, exist_ok=True)
    run_params = folder / "params.yaml"
    same = run_params.exists() and run_params.read_text() == text
    with atomic_path(run_params) as tmp:
        tmp.write_text(text)
    paths = DatasetPaths(dataset)
    encoder = None if reward == "sparse" else Path(encoder or paths.encoder(reward))
    md5 = hashlib.md5(encoder.read_bytes()).hexdigest() if encoder and encoder.exists() else None
    model, run_json = folder / "model.zip", folder / "run.json"
    trained = same and model.exists() and (folder / "agent/metrics.json").exists()
    if trained and run_json.exists():  # finished with the same params: with the same encoder too?
        trained = json.loads(run_json.read_text()).get("encoder_md5") == md5
    if not trained:
        run_agent(
            dataset, params.dataset(dataset), reward, params.checkpoint_every, params.task, params.agent,
            paths.demos, encoder, model, folder / "agent", progress=True, pairs=params.pairs,
        )  # fmt: skip
    common = [dataset, reward, "--params", str(run_params), "--model", str(model)]
    common += ["--encoder", str(encoder)] if encoder else []
    evaluate.main([*common, "--out", str(folder / "eval")])
    stall.main([*common, "--out", str(folder / "stall.json")])
    info = {
        "dataset": dataset, "reward": reward, "variant": variant_of(folder), "seed": params.agent.seed,
        "encoder_md5": md5, "overrides": over, "commit": commit(), "machine": machine(),
    }  # fmt: skip
    write_json(run_json, info)
    return info


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", help="a key of `datasets` in params.yaml")
    parser.add_argument("reward", choices=REWARDS)
    parser.add_argument("folder", type=Path, help="the run folder to write (created)")
    parser.add_argument("-S", "--set", action="append", default=[], metavar="KEY=VALUE", help="a params override")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"), help="the params the overrides apply to")
    parser.add_argument("--encoder", type=Path, help="the reward's encoder file (default: the pipeline's)")
    args = parser.parse_args(argv)
    info = run_probe(args.dataset, args.reward, args.folder, args.set, args.params, args.encoder)
    print(json.dumps(info, indent=1))


if __name__ == "__main__":
    run_cli(main)
