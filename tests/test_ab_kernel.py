"""bench/ab_kernel.py: the summary of two versions timed in turn, and its refusal of a version it cannot find."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import ab_kernel  # noqa: E402


def test_the_summary_reads_each_rounds_ratio():
    """A spell that doubles both versions' times in one round leaves that round's ratio alone: the median ratio
    is the code's, not the host's."""
    a = [100.0, 200.0, 101.0, 99.0]
    b = [95.0, 190.0, 96.0, 94.0]
    s = ab_kernel.summary(a, b)
    assert s["a_best"] == 99.0 and s["b_best"] == 94.0
    assert s["ratio_min"] == pytest.approx(94.0 / 99.0)
    assert s["ratio_max"] == pytest.approx(96.0 / 101.0)
    assert 0.949 < s["ratio_median"] < 0.951
    assert s["ratio_of_bests"] == pytest.approx(94.0 / 99.0)


def test_an_unknown_version_is_one_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="neither a folder with study/ nor a git revision"):
        ab_kernel.unpack("no-such-revision-xyz", tmp_path / "a")


def test_a_folder_with_the_package_is_taken_as_it_is():
    root = Path(ab_kernel.__file__).resolve().parent.parent
    assert ab_kernel.unpack(str(root), Path("/nonexistent")) == root
