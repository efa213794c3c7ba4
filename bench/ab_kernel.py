"""Two versions of the exact engine timed against each other, in turn (``make ab A=<rev> B=<rev>``).

A change to the kernel that gains a few percent is hard to see on this
shared host: its spells move a simulation's time by up to 2x within minutes,
more than the change. This script takes two versions of the code (git
revisions, or folders holding a ``study/`` package), unpacks each into a
folder of its own with its own numba cache, compiles both, and then runs a
short workload on each in turn, one process at a time on one core, for a
number of rounds. A spell falls on neighbouring runs alike, so the ratio of
each round's two times (B over A) is the figure to read; the minimum over
the rounds is each version's own time (the host adds its load, never takes
it away).

The workloads are ``bench/profile_kernel.py``'s (``workload``): ``pop40`` (40
gain sets within +-30 % of Table 3, ``pi``, physical backlash, ``run_many``),
``pop40-none`` (the same without backlash: the quiet steps), ``ga`` (Table-2
GA runs, seeds 0 and 1 in turn), ``one`` (Table 3's gains alone),
``simulate`` (Table 3's gains by ``study.simulate()``, the metrics only). Times
are a pass of the workload's, in ms.

Example::

    .venv/bin/python bench/ab_kernel.py --a HEAD~1 --b HEAD --rounds 8
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from profile_kernel import WORKLOADS  # noqa: E402  (the workloads are profile_kernel's: pop40, pop40-none, ga, one, simulate)

REPS_DEFAULT, REPS = 15, {"one": 300, "simulate": 300}  # a run's calls of the workload: a run takes tens of ms at least

# one run of a version: its own study package, profile_kernel's workload (one pass compiles or loads the
# kernel), then its best pass, ms
_RUN = """
import json, sys, time
sys.path.insert(0, sys.argv[3])
from profile_kernel import workload
run = workload(sys.argv[1])
run()
best = float("inf")
for _ in range(int(sys.argv[2])):
    t0 = time.perf_counter()
    run()
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"ms": best * 1e3}))
"""


def unpack(version: str, into: Path) -> Path:
    """A folder with ``version``'s ``study/`` and ``models/``: the folder itself if it holds a package, else the git
    revision unpacked (``git archive``) into ``into``."""
    path = Path(version)
    if (path / "study" / "__init__.py").is_file():
        return path.resolve()
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", version, "study", "models"], capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"ab_kernel: {version!r} is neither a folder with study/ nor a git revision: "
                         f"{archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def run(tree: Path, cache: Path, workload: str, reps: int, core: str | None) -> float:
    """One run of the workload on version ``tree`` with the numba cache ``cache``: its best pass, ms."""
    env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-c", _RUN, workload, str(reps), str(ROOT / "bench")]
    if core is not None:
        cmd = ["taskset", "-c", core, *cmd]
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"ab_kernel: the run in {tree} failed:\n{out.stderr.strip()}")
    return json.loads(out.stdout.strip().splitlines()[-1])["ms"]


def summary(a: list[float], b: list[float]) -> dict:
    """Each version's best and median time over the rounds, and the rounds' ratios B / A (median, range)."""
    ratios = [y / x for x, y in zip(a, b)]
    return {"a_best": min(a), "a_median": statistics.median(a), "b_best": min(b), "b_median": statistics.median(b),
            "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
            "ratio_of_bests": min(b) / min(a)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", default="HEAD~1", help="the version to compare against: a git revision or a folder")
    ap.add_argument("--b", default="HEAD", help="the version to time: a git revision or a folder")
    ap.add_argument("--workload", choices=WORKLOADS, default="pop40")
    ap.add_argument("--rounds", type=int, default=8, help="runs of each version, in turn")
    ap.add_argument("--reps", type=int, default=None,
                    help=f"calls of the workload in a run, its best the run's (default: {REPS}, else {REPS_DEFAULT})")
    ap.add_argument("--core", default="1", help="the core the runs are pinned to (taskset); 'none': not pinned")
    args = ap.parse_args(argv)
    if args.reps is None:
        args.reps = REPS.get(args.workload, REPS_DEFAULT)
    if args.rounds < 1 or args.reps < 1:
        raise SystemExit("ab_kernel: --rounds and --reps must be at least 1")
    core = None if args.core == "none" else args.core
    with tempfile.TemporaryDirectory(prefix="ab-kernel-") as tmp:
        trees = [unpack(v, Path(tmp) / name) for v, name in ((args.a, "a"), (args.b, "b"))]
        caches = [Path(tmp) / f"{name}-numba-cache" for name in "ab"]
        for name, tree, cache in zip("ab", trees, caches):
            print(f"{name}: {tree} (compiling, 1-2 min on a fresh cache) ...", flush=True)
            run(tree, cache, args.workload, 1, core)
        times = {"a": [], "b": []}
        for i in range(args.rounds):
            for name, tree, cache in zip("ab", trees, caches):
                times[name].append(run(tree, cache, args.workload, args.reps, core))
            print(f"round {i + 1}: a {times['a'][-1]:.3g} ms, b {times['b'][-1]:.3g} ms, "
                  f"b / a {times['b'][-1] / times['a'][-1]:.3f}", flush=True)
    s = summary(times["a"], times["b"])
    print(f"\n{args.workload}, {args.rounds} rounds, ms a pass of the workload:")
    print("| version | best | median of the rounds |\n|---|---|---|")
    print(f"| a ({args.a}) | {s['a_best']:.3g} | {s['a_median']:.3g} |")
    print(f"| b ({args.b}) | {s['b_best']:.3g} | {s['b_median']:.3g} |")
    print(f"\nb / a: {s['ratio_median']:.3f} (median of the rounds; {s['ratio_min']:.3f} to {s['ratio_max']:.3f}); "
          f"of the bests {s['ratio_of_bests']:.3f}")


if __name__ == "__main__":
    main()
