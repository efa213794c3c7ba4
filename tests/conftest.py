import os
import subprocess
import sys

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import study  # noqa: E402


@pytest.fixture(scope="session")
def model():
    return study.load_model()


def run_cli(*argv, **kw):
    """``python -m study ARGV`` in a subprocess, output captured as text."""
    return subprocess.run([sys.executable, "-m", "study", *argv], capture_output=True, text=True, **kw)


@pytest.fixture(scope="session")
def cli():
    return run_cli


# --- the installed wheel's cold start, in the background (tests/coldstart.py) --------------------------------------

_COLD: dict = {}  # the background cold start of this session: its folder and process


def pytest_collection_finish(session):
    """Start :mod:`coldstart` as soon as the suite is collected, if a selected test needs it."""
    if not any("cold_wheel" in getattr(item, "fixturenames", ()) for item in session.items):
        return
    import tempfile
    from pathlib import Path

    from coldstart import die_with_parent

    folder = Path(tempfile.mkdtemp(prefix="backlash-coldstart-"))
    log = open(folder / "coldstart.log", "w")
    proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("coldstart.py")), str(folder)],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
    _COLD.update(folder=folder, proc=proc, log=log)


def pytest_sessionfinish(session, exitstatus):
    """No cold start left running, and its folder removed."""
    if not _COLD:
        return
    import shutil

    if _COLD["proc"].poll() is None:
        _COLD["proc"].kill()
    _COLD["proc"].wait()
    _COLD["log"].close()
    shutil.rmtree(_COLD["folder"], ignore_errors=True)


@pytest.fixture(scope="session")
def cold_wheel() -> dict:
    """The installed wheel after its cold start (:mod:`coldstart`): ``python``, ``site``, ``work`` (a folder
    outside the checkout), ``env`` (a user's, with the start's numba cache), ``acc_cold`` (its saved
    accumulators) and ``bits`` (the cold run's return code and output)."""
    import json

    if not _COLD:
        pytest.fail("the cold start was not started (tests/conftest.py: pytest_collection_finish)")
    try:
        _COLD["proc"].wait(timeout=1800)
    except subprocess.TimeoutExpired:
        pytest.fail("the installed wheel's cold start took more than 30 min")
    done = _COLD["folder"] / "done.json"
    if not done.is_file():
        pytest.fail(f"the cold start ended without a record: {(_COLD['folder'] / 'coldstart.log').read_text()[-2000:]}")
    record = json.loads(done.read_text())
    assert "error" not in record, record["error"]
    assert record["install"]["returncode"] == 0, record["install"]["stderr"]
    from coldstart import user_env

    return {**record, "env": user_env(_COLD["folder"])}
