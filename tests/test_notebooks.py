"""The notebooks run headless, top to bottom, on this interpreter's kernel, and say what they should."""

import ast
import json
import math
import os
import re
import sys
from pathlib import Path

import nbclient
import nbformat
import numpy as np
import pytest

import study
from study.campaign import run_campaign
from study.ga import GASettings, run_ga
from study.objective import CachedObjective

ROOT = Path(__file__).resolve().parent.parent
EXPLORE = ROOT / "notebooks" / "explore.ipynb"
REPRODUCE = ROOT / "notebooks" / "reproduce.ipynb"
INTERACTIVE = ROOT / "notebooks" / "interactive.ipynb"
KERNEL = "backlash-study-tests"
CELL_TIMEOUT_S = 300
# the explore notebook's defaults (its parameters cell) and the GA size the test gives it
EXPLORE_GA = {"population": 8, "generations": 4}


@pytest.fixture
def kernel(tmp_path_factory, monkeypatch):
    """A kernelspec, first on JUPYTER_PATH, that starts ipykernel on ``sys.executable`` (the venv's python).

    The installed ``python3`` spec says only ``python``; a user-level or system spec of that name could
    win and start another interpreter, so the tests use a spec of their own.
    """
    kernels = tmp_path_factory.mktemp("jupyter") / "kernels"
    spec = kernels / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "backlash-study tests", "language": "python",
    }))
    monkeypatch.setenv("JUPYTER_PATH", os.pathsep.join(filter(None, [str(kernels.parent), os.environ.get("JUPYTER_PATH")])))
    # the kernel inherits the environment: reuse the project's numba cache (as the Makefile does)
    monkeypatch.setenv("NUMBA_CACHE_DIR", os.environ.get("NUMBA_CACHE_DIR") or str(ROOT / ".cache" / "numba"))
    return KERNEL


def execute(path: Path, kernel: str) -> nbformat.NotebookNode:
    """Run a notebook in memory from the repository root; raises on the first failing cell."""
    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("import sys\nprint(sys.prefix)", metadata={"tags": ["kernel-check"]}))
    client = nbclient.NotebookClient(nb, kernel_name=kernel, timeout=CELL_TIMEOUT_S, allow_errors=False,
                                     resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    # a cell tagged raises-exception is let through by nbclient: no error output is acceptable here either
    errors = [f"{o.ename}: {o.evalue}" for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors
    assert stdout(nb, "kernel-check").strip() == sys.prefix, "the notebook ran on another interpreter"
    return nb


def stdout(nb, tag: str) -> str:
    cells = [c for c in nb.cells if tag in c.get("metadata", {}).get("tags", [])]
    assert len(cells) == 1, f"expected one cell tagged {tag!r}, found {len(cells)}"
    return "".join(o.text for o in cells[0].outputs if o.output_type == "stream" and o.name == "stdout")


def printed_float(text: str, label: str) -> float:
    found = re.search(rf"{re.escape(label)} = (\S+)", text)
    assert found, f"{label!r} not printed in {text!r}"
    return float(found.group(1))


def test_explore_notebook_runs(kernel, monkeypatch):
    monkeypatch.setenv("EXPLORE_GA_POPULATION", str(EXPLORE_GA["population"]))
    monkeypatch.setenv("EXPLORE_GA_GENERATIONS", str(EXPLORE_GA["generations"]))
    nb = execute(EXPLORE, kernel)

    model = study.load_model()
    # the step response of the parameters cell: Table 3 gains, pi, physical backlash of 1 deg, 5 s
    itae = printed_float(stdout(nb, "metrics"), "ITAE")
    ref = study.simulate(model, variant="pi", gains=model.published_gains, backlash_model="physical",
                         backlash_deg=1.0, horizon=5.0).metrics["itae"]
    assert math.isfinite(itae) and itae > 0
    assert itae == pytest.approx(ref, rel=1e-9)

    # the GA took its size from the environment, and is the seeded run anyone gets
    ga_text = stdout(nb, "ga")
    assert f"population {EXPLORE_GA['population']}, generations {EXPLORE_GA['generations']}" in ga_text
    J = printed_float(ga_text, "best objective J")
    assert math.isfinite(J)
    objective = CachedObjective.for_model(model, variant="pi", backlash_model="physical", backlash_deg=1.0,
                                          play="total", horizon=5.0)
    res = run_ga(objective, GASettings.from_model(model, **EXPLORE_GA), seed=0)
    assert J == pytest.approx(res.objective, rel=1e-12)

    # the figures were drawn inline (the Agg backend chosen by study.plotting did not swallow them)
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 6, f"only {len(images)} figures displayed"


def check_interactive(nb: nbformat.NotebookNode) -> None:
    """The executed interactive notebook showed what ``study.simulate`` gives for its default and moved controls."""
    model = study.load_model()
    # the default response, drawn once as cell output: Table 3 gains, pi, physical backlash of 1 deg, 5 s
    default = stdout(nb, "default")
    ref = study.simulate(model, variant="pi", gains=model.published_gains, backlash_model="physical",
                         backlash_deg=1.0, horizon=5.0).metrics
    assert printed_float(default, "ITAE") == pytest.approx(ref["itae"], rel=1e-12)
    assert printed_float(default, "overshoot") == pytest.approx(ref["overshoot_pct"], rel=1e-12)
    cell = next(c for c in nb.cells if "default" in c.get("metadata", {}).get("tags", []))
    assert any("image/png" in o.get("data", {}) for o in cell.outputs), "the default response drew no figure"

    # the controls moved (kp 30, parallel, 2 deg): what the notebook shows is the simulation of those settings
    check = stdout(nb, "check")
    found = re.search(r"settings = (\{.*\})", check)
    assert found, check
    assert ast.literal_eval(found.group(1)) == {
        "kp": 30.0, "ki": model.published_gains[1], "kp1": model.published_gains[2], "kd1": model.published_gains[3],
        "variant": "parallel", "backlash_model": "physical", "backlash_deg": 2.0, "horizon": 5.0}
    moved = study.simulate(model, variant="parallel", gains=(30.0, *model.published_gains[1:]),
                           backlash_model="physical", backlash_deg=2.0, horizon=5.0).metrics
    for key in ("itae", "overshoot_pct", "rise_time_s", "settling_time_s"):
        assert printed_float(check, key) == pytest.approx(moved[key], rel=1e-12), key
    assert "stable = True" in check and moved["stable"]
    assert moved["itae"] != pytest.approx(ref["itae"], rel=1e-3)  # the move changed the response

    # the redraw was timed, and a simulation is part of it
    timing = stdout(nb, "timing")
    redraw_ms, simulate_ms = printed_float(timing, "one redraw"), printed_float(timing, "simulation")
    assert 0 < simulate_ms < redraw_ms < CELL_TIMEOUT_S * 1e3


def test_interactive_notebook_runs(kernel):
    nb = execute(INTERACTIVE, kernel)
    check_interactive(nb)
    assert stdout(nb, "setup") == "", "the sliders' package should be installed in the test environment"
    # the panel of controls was displayed (the check cell moved them and asserted that the image was redrawn)
    views = [o for c in nb.cells for o in c.get("outputs", []) if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(views) == 1, f"expected the one panel of controls, found {len(views)} widget views"


@pytest.mark.slow
def test_interactive_notebook_without_ipywidgets(kernel, monkeypatch, tmp_path):
    """Without ipywidgets the notebook says what to install, in one line, and still shows and checks the responses."""
    (tmp_path / "ipywidgets.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'ipywidgets' (blocked by the test)\", name='ipywidgets')\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    nb = execute(INTERACTIVE, kernel)
    setup = stdout(nb, "setup").splitlines()
    assert len(setup) == 1 and "pip install 'backlash-study[notebooks]'" in setup[0], setup
    check_interactive(nb)


def test_reproduce_notebook_runs(kernel, monkeypatch, tmp_path):
    if not REPRODUCE.exists():
        pytest.skip(f"{REPRODUCE.relative_to(ROOT)} is not written yet")
    for ga in ("haupt", "matlab"):
        df = run_campaign(out=tmp_path / f"ga-{ga}", variants=("pi", "parallel"), gas=(ga,), seeds=(0, 1, 2),
                          progress=False, ga_overrides={"population": 8, "generations": 4})
        assert len(df) == 6 and np.all(np.isfinite(df["objective"]))
    figures = tmp_path / "fig"  # not created here: the notebook makes the folder it is given
    monkeypatch.setenv("BACKLASH_RESULTS", str(tmp_path))
    monkeypatch.setenv("BACKLASH_FIGURES", str(figures))
    execute(REPRODUCE, kernel)
    assert list(figures.rglob("*.png")), f"no PNG written into {figures}"
