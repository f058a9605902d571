"""dvc.yaml's code deps cannot drift: each stage's deps cover every module under stages/ that its command
imports, directly or not (a package folder covers its files), so a change to any of them reruns the stage."""

import ast
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def module_file(module: str) -> Path | None:
    p = ROOT / Path(*module.split("."))
    if (p / "__init__.py").exists():
        return p / "__init__.py"
    return p.with_suffix(".py") if p.with_suffix(".py").exists() else None


def imported(path: Path) -> set[str]:
    """The `stages.*` names a file imports (`from a import b` gives a and a.b: b may be a module)."""
    package = ".".join(path.relative_to(ROOT).parent.parts)
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return {n for n in names if n.split(".")[0] == "stages"}


def import_closure(module: str) -> set[Path]:
    """Every file under stages/ that `python -m <module>` runs: modules, their packages' __init__, __main__."""
    seen: set[Path] = set()
    todo = [module]
    main = ROOT / Path(*module.split(".")) / "__main__.py"
    if main.exists():
        seen.add(main)
        todo += imported(main)
    while todo:
        parts = todo.pop().split(".")
        for i in range(1, len(parts) + 1):
            f = module_file(".".join(parts[:i]))
            if f is not None and f not in seen:
                seen.add(f)
                todo += imported(f)
    return seen


def uncovered(stages: dict) -> dict[str, list[str]]:
    """Per stage of a loaded dvc.yaml, the imported files its deps do not cover."""
    out = {}
    for name, stage in stages.items():
        body = stage.get("do", stage)
        module = body["cmd"].split("python -m ", 1)[1].split()[0]
        deps = [d.rstrip("/") for d in body["deps"]]
        files = (str(f.relative_to(ROOT)) for f in import_closure(module))
        missing = sorted(f for f in files if not any(f == d or f.startswith(d + "/") for d in deps))
        if missing:
            out[name] = missing
    return out


def load_stages() -> dict:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def test_every_stage_depends_on_all_the_code_it_runs():
    assert uncovered(load_stages()) == {}


def test_a_dep_left_out_is_caught():
    stages = load_stages()
    stages["pairs"]["do"]["deps"].remove("stages/expert/oracle.py")
    stages["agent"]["deps"].remove("stages/agent/resume.py")
    assert uncovered(stages) == {"pairs": ["stages/expert/oracle.py"], "agent": ["stages/agent/resume.py"]}
