"""The envs work where numba can write no cache: HOME missing or unusable and the installed
package read-only (containers, service accounts). They compile in memory with one warning.

The package is copied to a temporary directory with every `__pycache__` replaced by a plain
file: a path that cannot become a directory stands for a read-only one even when the tests
run as root, who may write anywhere.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import puba_env

SCRIPT = """
import warnings
warnings.simplefilter("always")
import gymnasium as gym, numpy as np, puba_env
assert puba_env.__file__.startswith({root!r}), puba_env.__file__
env = gym.make("Puba-Reach-v0")
env.reset(seed=0)
for _ in range(3):
    env.step(np.zeros(14, np.float32))
venv = gym.make_vec("Puba-Reach-v0", num_envs=8, vectorization_mode="vector_entry_point")
venv.reset(seed=0)
venv.step(np.zeros((8, 14), np.float32))
print("stepped")
"""


@pytest.fixture(scope="module")
def unwritable_copy(tmp_path_factory):
    root = tmp_path_factory.mktemp("ro_install")
    src = Path(puba_env.__file__).parent
    shutil.copytree(src, root / "puba_env", ignore=shutil.ignore_patterns("__pycache__"))
    for d in (root / "puba_env").rglob("*"):
        if d.is_dir() and any(d.glob("*.py")):
            (d / "__pycache__").write_text("not a directory")
    (root / "puba_env" / "__pycache__").write_text("not a directory")
    return root


def test_envs_run_without_a_writable_numba_cache(unwritable_copy):
    """HOME unset and HOME unusable, each in its own interpreter; the two compile side by side
    (each compiles every kernel from scratch)."""
    procs = {}
    for home in ("unset", "unusable"):
        env = {k: v for k, v in os.environ.items()
               if k not in ("HOME", "NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "PYTHONPATH")}
        env["PYTHONPATH"] = str(unwritable_copy)
        if home == "unusable":
            env["HOME"] = str(unwritable_copy / "puba_env" / "__pycache__")  # a file
        procs[home] = subprocess.Popen(
            [sys.executable, "-c", SCRIPT.format(root=str(unwritable_copy))], env=env,
            cwd=unwritable_copy, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for home, proc in procs.items():
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, (home, err[-3000:])
        assert "stepped" in out, home
        warned = err.count("no writable cache directory")
        # With HOME unset numba may still find the account's home directory through the
        # password database (and cache there); with an unusable HOME there is nowhere left
        # to cache.
        if home == "unusable":
            assert warned == 1, err[-3000:]
        else:
            assert warned <= 1
