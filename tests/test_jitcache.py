"""numba's cache follows every source a compiled function depends on (numba keys it by the function's own file)."""

import copy
import os
import shutil

import numba
import pytest

from study import jitcache
from study import kernel as kernel_module


def _package_copy(tmp_path):
    package = tmp_path / "study"
    shutil.copytree(jitcache.PACKAGE, package, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return package


def _key(module, package):
    return jitcache.source_key.__wrapped__(module, package)  # uncached: the files change under it


def test_an_edit_of_a_module_the_kernel_calls_gives_the_kernel_a_new_cache_folder(tmp_path):
    package = _package_copy(tmp_path)
    before = {m: _key(m, package) for m in ("kernel", "accumulator", "routh", "linear")}
    with open(package / "accumulator.py", "a") as f:
        f.write("\n# an edit\n")
    after = {m: _key(m, package) for m in before}
    assert after["kernel"] != before["kernel"]  # the kernel inlines accumulator's pieces
    assert after["accumulator"] != before["accumulator"]
    assert after["routh"] == before["routh"] and after["linear"] == before["linear"]  # they do not import it
    with open(package / "discretise.py", "a") as f:  # the kernel takes a constant from it (TAYLOR_TOL)
        f.write("\n# an edit\n")
    assert _key("kernel", package) != after["kernel"]


def test_an_edit_outside_the_compiled_code_keeps_the_cache(tmp_path):
    package = _package_copy(tmp_path)
    before = _key("kernel", package)
    for name in ("cli.py", "campaign.py", "plotting.py"):
        with open(package / name, "a") as f:
            f.write("\n# an edit\n")
    assert _key("kernel", package) == before


def test_the_kernel_is_cached_in_its_versions_folder_and_numbas_setting_is_restored():
    from study import kernel

    locator = getattr(getattr(kernel.run_population, "_cache", None), "_cache_path", None)
    if locator is None:
        pytest.skip("a numba of other internals")
    assert locator.startswith(jitcache.cache_folder("kernel") + os.sep)
    assert jitcache.source_key("kernel") in locator
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")  # other numba code is not affected


def test_a_new_version_prunes_the_oldest_folders_of_its_module_only(tmp_path, monkeypatch):
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    old = [tmp_path / f"backlash-study-kernel-{i:016x}" for i in range(6)]
    for i, folder in enumerate(old):
        folder.mkdir()
        os.utime(folder, (1e9 + i, 1e9 + i))  # the last is the newest
    others = [tmp_path / "backlash-study-routh-0123456789abcdef", tmp_path / "someone-elses-cache"]
    for folder in others:
        folder.mkdir()
    current = jitcache.cache_folder.__wrapped__("kernel")
    assert os.path.isdir(current) and os.path.dirname(current) == str(tmp_path)
    kept = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("backlash-study-kernel-"))
    assert kept == sorted([os.path.basename(current)] + [p.name for p in old[-(jitcache.KEEP_VERSIONS - 1):]])
    assert all(folder.is_dir() for folder in others)
    jitcache.cache_folder.__wrapped__("kernel")  # the same version again prunes nothing
    assert len([p for p in tmp_path.iterdir() if p.name.startswith("backlash-study-kernel-")]) == len(kept)


def test_an_unusable_cache_setting_falls_back_to_a_usable_folder(tmp_path, monkeypatch):
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(blocked))
    monkeypatch.setattr(jitcache, "AppDirs", lambda *a, **k: type("D", (), {"user_cache_dir": str(tmp_path / "user")}))
    folder = jitcache.cache_folder.__wrapped__("routh")
    assert folder.startswith(str(tmp_path / "user") + os.sep) and os.path.isdir(folder)


def test_the_faster_inliner_builds_each_inlined_function_once_a_compile_with_the_same_results(monkeypatch):
    from numba.core.inline_closurecall import InlineWorker

    assert jitcache._faster_inlining() is False  # applied once, at import, under the pinned numba
    assert InlineWorker._study_faster
    builds = []
    run_untyped_passes = InlineWorker.run_untyped_passes

    def counted(self, func, enable_ssa=False):
        builds.append(func.__name__)
        return run_untyped_passes(self, func, enable_ssa)

    monkeypatch.setattr(InlineWorker, "run_untyped_passes", counted)

    @numba.njit(inline="always")
    def leaf(x):
        y = 0.0
        for k in range(3):
            y += x * k + 0.1
        return y

    @numba.njit(inline="always")
    def mid(x):
        return leaf(x) * leaf(2.0 * x) - leaf(3.0 * x)

    @numba.njit
    def top(x):
        return mid(x) + mid(x + 1.0) / 3.0 + leaf(x)

    values = [top(x) for x in (0.3, -1.7, 12.5)]
    # numba alone builds mid twice and leaf seven times (each call site, and again inside each copy of mid)
    assert sorted(builds) == ["leaf", "mid"]
    # the same operations in the same order as in Python: the same bits (py_func compiles mid and leaf apart)
    assert values == [top.py_func(x) for x in (0.3, -1.7, 12.5)]


def _ssa_test_function(x, n):
    # variables assigned in several branches and loops, read after them: SSA violators with phis to place
    y, z, w = 0.0, 1.0, x
    for k in range(n):
        if k % 3 == 0:
            y = y + x * k
            w = w - y
        elif k % 3 == 1:
            z = z * 0.5 + y
        else:
            y, z = z, y
        while w > 10.0:
            w = w * 0.25
    if y > z:
        t = y - z
    else:
        t = z - y + w
    return t + y * z - w


def _statements(blocks):
    """Each block's statements as text, phis with their incoming blocks and values."""
    out = []
    for label in sorted(blocks):
        for stmt in blocks[label].body:
            value = getattr(stmt, "value", None)
            phi = (tuple(value.incoming_blocks), tuple(map(str, value.incoming_values))) \
                if getattr(value, "op", None) == "phi" else None
            out.append((label, str(stmt), phi))
    return out


@pytest.mark.parametrize("func", [_ssa_test_function, kernel_module.slow_step.py_func, kernel_module.full_step.py_func])
def test_the_faster_ssa_pass_gives_numbas_ir(func):
    from numba.core import ssa
    from numba.core.compiler import run_frontend

    assert jitcache._faster_ssa() is False  # applied once, at import, under the pinned numba
    blocks = run_frontend(func).blocks
    plain = copy.deepcopy(blocks)
    mended = ssa._run_ssa(blocks)
    assert _statements(mended) == _statements(ssa._run_ssa.numba_own(plain))
    assert any(getattr(s, "value", None) is not None and getattr(s.value, "op", None) == "phi"
               for b in mended.values() for s in b.body)  # the case that needs the rewrite's care


def test_the_faster_ssa_pass_compiles_to_the_same_results():
    f = numba.njit(_ssa_test_function)
    assert [f(x, n) for x, n in ((0.3, 7), (-2.5, 12), (11.0, 30))] == \
        [_ssa_test_function(x, n) for x, n in ((0.3, 7), (-2.5, 12), (11.0, 30))]
