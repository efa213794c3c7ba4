import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import study  # noqa: E402


@pytest.fixture(scope="session")
def model():
    return study.load_model()
