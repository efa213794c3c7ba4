import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import study  # noqa: E402

PAPER_GAINS = (48.1875, 96.7149, 5.9591, 0.5060)


@pytest.fixture(scope="session")
def model():
    return study.load_model()
