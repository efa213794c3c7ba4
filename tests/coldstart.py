"""The installed wheel's cold start, run beside the test suite: ``python tests/coldstart.py FOLDER``.

A new user installs the wheel and runs it on an empty numba cache, so the kernel's first compile
(1.5-2 min on one core) happens there. Two tests need such a process: the installed wheel's smoke
test (``test_packaging``) and the check that a process that compiles the kernel gets the bits of
one that finds it cached (``test_engine``). One cold start serves both, and ``conftest.py`` starts
it in the background as soon as the suite is collected, so that it compiles on the machine's
second core while the suite runs on the first (each compile is single-threaded). Before, the
suite ran three first compiles one after the other (its own, the wheel's, the bits test's child).

This script, with FOLDER empty:

1. builds the project's wheel from a copy of the sources (:func:`build_wheel`);
2. installs it without dependencies into ``FOLDER/venv``, whose only other path is the test
   virtualenv's site-packages, read through a ``.pth`` file: the checkout's editable install is
   then not active, so ``study`` can only come from the wheel;
3. runs :data:`BITS_CODE` there, in ``FOLDER/elsewhere`` on the empty cache ``FOLDER/numba``:
   it compiles the kernel and saves the accumulators of 16 gain sets to ``FOLDER/acc_cold.npy``;
4. writes ``FOLDER/done.json`` last: the paths, and each stage's return code and output.

It ends with the process that started it (Linux: ``PR_SET_PDEATHSIG``), and so do its children.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import tomllib
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# 16 gain sets of the feedback variant with the physical backlash: gain set 15 once differed in its last bits
# between a fresh compile and a cached load (study.engine.use_cached_kernel). Prints whether the kernel was
# cached before the run and after it.
BITS_CODE = """
import sys
import numpy as np
import study
from study.engine import ExactEngine, kernel_is_cached
model = study.load_model()
G = np.array(model.published_gains) * np.random.default_rng(2024).uniform(0.7, 1.3, size=(16, 4))
sc = study.Scenario.from_model(model, variant="feedback", backlash_model="physical", horizon=5.0)
was_cached = kernel_is_cached()
acc = ExactEngine.run_many(model, sc, G)[0]
np.save(sys.argv[1], acc)
print(was_cached, kernel_is_cached())
"""


def die_with_parent() -> None:
    """``preexec_fn`` and start-up of this script: SIGKILL when the parent goes (Linux; elsewhere nothing)."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1


def _build_isolation_args() -> list[str]:
    """``--no-build-isolation`` when this interpreter can build the wheel itself (fast, offline), else ``[]``."""
    spec = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    try:
        import setuptools
    except ImportError:
        return []
    version = tuple(int(x) for x in re.findall(r"\d+", setuptools.__version__)[:2])
    need = tuple(int(x) for x in re.search(r"setuptools>=([\d.]+)", " ".join(spec)).group(1).split(".")[:2])
    # setuptools before 70.1 needs the wheel package for bdist_wheel
    has_bdist_wheel = version >= (70, 1) or importlib.util.find_spec("wheel") is not None
    return ["--no-build-isolation"] if version >= need and has_bdist_wheel else []


def build_wheel(src: Path, out: Path) -> Path:
    """The project's wheel in ``out``, built from a copy of the sources in ``src`` (no build/ left in the
    checkout). Raises ``RuntimeError`` with pip's message if the build fails."""
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "study", src / "study", ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", *_build_isolation_args(), "-w", str(out), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"pip wheel failed: {proc.stderr[-2000:]}")
    (whl,) = out.glob("backlash_study-*.whl")
    return whl


def user_env(folder: Path) -> dict[str, str]:
    """The environment of a user's process: no PYTHONPATH or PYTHONHOME, the numba cache in ``folder/numba``."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["NUMBA_CACHE_DIR"] = str(folder / "numba")
    return env


def _stage(cmd, **kw) -> dict:
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, preexec_fn=die_with_parent, **kw)
    return {"returncode": p.returncode, "stdout": p.stdout, "stderr": p.stderr[-4000:]}


def cold_start(folder: Path) -> dict:
    """Steps 1-3 of the module docstring in ``folder``; the record that ``done.json`` holds."""
    (folder / "src").mkdir()
    (folder / "wheel").mkdir()
    whl = build_wheel(folder / "src", folder / "wheel")
    env_dir = folder / "venv"
    venv.create(env_dir, with_pip=False, symlinks=True)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "project-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    record = {"wheel": str(whl), "python": str(python), "site": str(site), "work": str(folder / "elsewhere"),
              "acc_cold": str(folder / "acc_cold.npy")}
    record["install"] = _stage([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps",
                                "--no-index", whl], timeout=300)
    if record["install"]["returncode"] == 0:
        (folder / "elsewhere").mkdir()
        record["bits"] = _stage([python, "-c", BITS_CODE, record["acc_cold"]], cwd=folder / "elsewhere",
                                env=user_env(folder), stdin=subprocess.DEVNULL, timeout=1200)
    return record


def main(folder: str) -> int:
    die_with_parent()
    folder = Path(folder)
    try:
        record = cold_start(folder)
    except Exception as exc:  # the fixture reports it: the suite's tests that need the wheel fail with it
        record = {"error": f"{type(exc).__name__}: {exc}"}
    tmp = folder / "done.json.tmp"
    tmp.write_text(json.dumps(record))
    tmp.replace(folder / "done.json")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
