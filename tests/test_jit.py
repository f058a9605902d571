import os
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from stages.jit import depends_on

ROOT = Path(__file__).resolve().parents[1]
CALLEE = "import numba\n\n@numba.njit(cache=True)\ndef value():\n    return {}\n"
CALLER = """import numba
from callee import value
from stages.jit import depends_on

{decorator}
@numba.njit(cache=True)
def twice():
    return 2 * value()
"""


def _run(tmp_path: Path, module: str) -> str:
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"}
    env.pop("NUMBA_DISABLE_JIT", None)
    out = subprocess.run(
        [sys.executable, "-c", f"import {module}; print({module}.twice())"],
        cwd=tmp_path, env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return out.stdout.strip()


def test_a_kernel_recompiles_when_a_kernel_it_calls_is_edited(tmp_path):
    (tmp_path / "callee.py").write_text(CALLEE.format(1))
    (tmp_path / "plain.py").write_text(CALLER.format(decorator=""))
    (tmp_path / "tracked.py").write_text(CALLER.format(decorator="@depends_on(value)"))
    assert _run(tmp_path, "plain") == "2" and _run(tmp_path, "tracked") == "2"  # compiled and cached
    (tmp_path / "callee.py").write_text(CALLEE.format(21))
    # Without depends_on numba runs the cached machine code of the old callee (the cache is in use) ...
    assert _run(tmp_path, "plain") == "2"
    # ... with it, the edit is seen.
    assert _run(tmp_path, "tracked") == "42"


def test_depends_on_needs_a_cached_kernel():
    with pytest.raises(TypeError, match="cache=True"):
        depends_on()(numba.njit(lambda: 1))
