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
