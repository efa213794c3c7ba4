"""Packaging: written files follow the umask, the wheel holds every subpackage and the default model,
the pins agree with requirements.lock, and an installed wheel runs from any folder (issue 10)."""

import ast
import json
import os
import re
import stat
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from coldstart import build_wheel

import study
from study.atomic import atomic_write, atomic_write_text, current_umask
from study.model_spec import PAPER_MODEL

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# packages the commands import only on request; `pip install .` must run simulate, tune and campaign without them
EXTRAS_ONLY = ("mistune", "cma", "pymoo", "dask", "distributed")


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_written_files_follow_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        assert current_umask() == umask
        atomic_write_text(tmp_path / "a" / "text.md", "x\n")
        atomic_write(tmp_path / "frame.csv", lambda tmp: Path(tmp).write_text("a,b\n"))
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a" / "text.md") == mode
    assert _mode(tmp_path / "frame.csv") == mode
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["frame.csv", "text.md"]  # no temporary left


def test_reading_the_umask_leaves_it_unchanged():
    old = os.umask(0o027)
    try:
        current_umask()
        current_umask()
    finally:
        assert os.umask(old) == 0o027


def test_the_checkouts_model_file_is_the_packaged_one():
    """``--model models/paper.toml`` (the Makefile's MODEL) and ``load_model()`` read the same bytes."""
    assert (ROOT / "models" / "paper.toml").resolve() == PAPER_MODEL.resolve()
    assert PAPER_MODEL.resolve().is_relative_to(Path(study.__file__).resolve().parent)
    assert study.load_model(ROOT / "models" / "paper.toml").sha256 == study.load_model().sha256


def _pins(requirements) -> dict[str, str]:
    out = {}
    for req in requirements:
        m = re.fullmatch(r"([A-Za-z0-9_.-]+)(\[[^\]]*\])?==([^;\s]+)", req.strip())
        if m and m.group(1).lower() != "backlash-study":
            out[re.sub(r"[-_.]+", "-", m.group(1)).lower()] = m.group(3)
    return out


def test_pyproject_pins_are_the_locks():
    lock = _pins(line for line in (ROOT / "requirements.lock").read_text().splitlines() if "==" in line)
    project = PYPROJECT["project"]
    reqs = [*project["dependencies"], *(r for rs in project["optional-dependencies"].values() for r in rs)]
    loose = [r for r in reqs if "==" not in r and not r.startswith("backlash-study[")]
    assert not loose, f"pyproject.toml requirements without a pin: {loose}"
    differ = {n: (v, lock.get(n)) for n, v in _pins(reqs).items() if lock.get(n) != v}
    assert not differ, f"pyproject.toml pin vs requirements.lock: {differ}"


def test_runtime_imports_are_declared():
    """Every third-party module the package imports is a dependency or an extra's."""
    declared = set(_pins([*PYPROJECT["project"]["dependencies"],
                          *(r for rs in PYPROJECT["project"]["optional-dependencies"].values() for r in rs)]))
    imported = set()
    for path in (ROOT / "study").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"study"}
    # the import names of this project's dependencies are their distribution names
    missing = sorted(m for m in third_party if m.replace("_", "-") not in declared)
    assert not missing, f"imported but not in pyproject.toml: {missing}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel, built from a copy of the sources (no build/ left in the checkout)."""
    try:
        return build_wheel(tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("wheel"))
    except RuntimeError as exc:
        pytest.fail(str(exc))


def test_wheel_holds_every_subpackage_and_the_default_model(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for required in ("study/__init__.py", "study/report/__init__.py", "study/report/document.py",
                     "study/models/paper.toml"):
        assert required in names, f"{wheel.name} lacks {required}"
    packaged = zipfile.ZipFile(wheel).read("study/models/paper.toml")
    assert packaged == PAPER_MODEL.read_bytes()
    assert not [n for n in names if n.startswith(("tests/", "models/", "bench/"))]
    metadata = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "Requires-Dist: tqdm==" in metadata and "extra == \"report\"" in metadata


# run in the installed copy with the extras' packages made unimportable: the core commands must not need them
_BLOCKED_RUN = """
import runpy, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked: an extra)")
sys.meta_path.insert(0, Block())
sys.argv = ["study", *sys.argv[1:]]
runpy.run_module("study", run_name="__main__", alter_sys=True)
"""


@pytest.mark.slow
def test_installed_wheel_runs_from_any_folder(cold_wheel):
    """The wheel installed in a virtualenv of its own (``coldstart.py``), run from a folder outside the
    checkout, after its cold start compiled the kernel: ``study`` comes from the wheel, and so does the
    default model; simulate, tune and campaign run without the extras."""
    python, site, work = Path(cold_wheel["python"]), Path(cold_wheel["site"]), Path(cold_wheel["work"])
    env_dir = python.parent.parent

    def run(*args):
        p = subprocess.run([str(a) for a in args], cwd=work, env=cold_wheel["env"], capture_output=True, text=True,
                           timeout=600)
        assert p.returncode == 0, f"{args}: {p.stderr[-2000:]}"
        return p.stdout

    where = json.loads(run(python, "-c", "import json, study, study.model_spec as m; "
                                         "print(json.dumps([study.__file__, str(m.PAPER_MODEL), study.load_model().name]))"))
    assert Path(where[0]).resolve().is_relative_to(site.resolve()), where
    assert Path(where[1]).resolve().is_relative_to(site.resolve()) and where[2] == "paper", where
    sim = json.loads(run(env_dir / "bin" / "backlash-study", "simulate", "--json"))
    assert sim["itae"] > 0
    blocked = ["-c", _BLOCKED_RUN.format(blocked=set(EXTRAS_ONLY))]
    tune = json.loads(run(python, *blocked, "tune", "--generations", "2", "--population", "6", "--json"))
    assert set(tune["gains"]) == {"kp", "ki", "kp1", "kd1"}
    run(python, *blocked, "campaign", "--seeds", "0-1", "--population", "6", "--generations", "2", "--workers", "2",
        "--out", "camp")
    assert (work / "camp" / "results.parquet").is_file()
    assert not list(work.glob("camp/*.tmp")) and not (work / "models").exists()
