"""Where the exact engine's time goes, sampled by ``perf`` (``make profile``; Linux with ``perf`` installed).

``perf record -e cpu-clock`` samples a process that loops over a workload; the
kernel's compiled code lives in anonymous memory, so this script compiles the
kernel in that process (a fresh numba cache in a temporary folder: a cached
library keeps no symbols), writes perf's symbol map of its functions
(``/tmp/perf-<pid>.map``) and reads the samples back by function. The groups
are the README's ("Where a population's time goes, sampled"):

- the block's step (``run_block``: the quiet map, the quiet test and its graze
  test, the metric pieces, the commit);
- full steps (``full_step``, ``lane_full_step``);
- the switch search (``_first_crossing``, ``_poly_fd``);
- metric pieces split (``lane_split`` and the accumulator's functions);
- outside the kernel (the interpreter, numpy, CasADi, the C library).

Workloads: ``pop40`` (40 gain sets within +-30 % of Table 3, ``pi``, physical
backlash, ``run_many``), ``pop40-none`` (the same without backlash: quiet block
steps and metric pieces), ``ga`` (Table-2 GA runs, seeds 0 and 1), ``one``
(Table 3's gains, ``run_many``), ``simulate`` (Table 3's gains by
``study.simulate()`` with the metrics only: the kernel and its Python around
it). The compile takes 1.5-2 minutes.

``--annotate N`` also prints, for the N functions with the most samples, their
hottest windows of instructions with the samples of each (the code read from
the process's memory and disassembled by ``objdump``): where inside a compiled
function the time goes. A sample falls on the instruction that waits, often
the one after a slow one (a division, a load).

Example::

    .venv/bin/python bench/profile_kernel.py --workload pop40 --seconds 20 --annotate 3
"""

from __future__ import annotations

import argparse
import bisect
import ctypes
import itertools
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter

GROUPS = {
    "the block's step": ("run_block", "_lane_grazes"),
    "full steps": ("full_step", "lane_full_step"),
    "switch search": ("_first_crossing", "_poly_fd", "_poly_root", "_poly_at"),
    "metric pieces split": ("lane_split", "accumulator"),
}
WORKLOADS = ("pop40", "pop40-none", "ga", "one", "simulate")
WINDOW = 24  # instructions in an annotated window


def _short(name: str) -> str:
    """A mangled numba name as ``module.function`` (``_ZN5study6kernel9run_blockB3v18...`` -> ``kernel.run_block``;
    its Python wrapper and its C entry point fold into it)."""
    s = name[len("cfunc."):] if name.startswith("cfunc.") else name
    if not s.startswith("_ZN"):
        return name
    i, parts = 3, []
    while i < len(s) and s[i].isdigit():  # <length><name> until numba's own suffix
        j = i
        while s[j].isdigit():
            j += 1
        parts.append(s[j:j + int(s[i:j])])
        i = j + int(s[i:j])
    parts = [p for p in parts if p not in ("cpython", "study")]
    return ".".join(parts) or name


def _functions(library) -> dict:
    """Address -> (size, name) of every function of a compiled library and the libraries it links."""
    out, seen = {}, set()

    def walk(lib):
        if id(lib) in seen:
            return
        seen.add(id(lib))
        try:
            obj = lib._get_compiled_object()
        except ValueError:  # a library numba keeps no object code of (its runtime's)
            obj = b""
        nm = ""
        if obj:
            with tempfile.NamedTemporaryFile(suffix=".o") as f:
                f.write(obj)
                f.flush()
                nm = subprocess.run(["nm", "-S", "--defined-only", f.name], capture_output=True, text=True).stdout
        for line in nm.splitlines():
            fields = line.split()
            if len(fields) == 4 and fields[2] in "tT":
                address = lib.get_pointer_to_function(fields[3])
                if address:
                    out[address] = (int(fields[1], 16), fields[3])
        for sub in getattr(lib, "_linking_libraries", ()):
            walk(sub)

    walk(library)
    return out


def workload(name: str):
    """A callable running one pass of the workload (the kernel compiled on its first call)."""
    import numpy as np

    import study
    from study import engine
    from study.ga import GASettings, run_ga
    from study.objective import CachedObjective

    model = study.load_model()
    g = np.array(model.published_gains)
    if name == "ga":
        settings = GASettings.from_model(model)
        scenario = study.Scenario.from_model(model, variant="pi")
        seeds = itertools.count()
        return lambda: run_ga(CachedObjective(model, scenario), settings, next(seeds) % 2)
    scenario = study.Scenario.from_model(model, variant="pi",
                                         backlash_model="none" if name == "pop40-none" else "physical")
    if name == "simulate":
        return lambda: study.simulate(model, scenario=scenario, trajectory=False)
    G = g[None, :] if name == "one" else g * np.random.default_rng(2024).uniform(0.7, 1.3, (40, 4))
    return lambda: engine.ExactEngine.run_many(model, scenario, G)


def _group(symbol: str, dso: str) -> str:
    if "[JIT]" not in dso and not symbol.startswith("_ZN"):
        return "outside the kernel"
    short = _short(symbol)
    for group, names in GROUPS.items():
        if any(short.endswith("." + n) or short.startswith(n + ".") for n in names):
            return group
    return "other kernel code"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workload", choices=WORKLOADS, default="pop40")
    parser.add_argument("--seconds", type=float, default=20.0, help="sampling time (default 20)")
    parser.add_argument("--annotate", type=int, default=0, metavar="N",
                        help="the hottest instructions of the N functions with the most samples (needs objdump)")
    args = parser.parse_args(argv)
    if sys.platform != "linux" or shutil.which("perf") is None or shutil.which("nm") is None:
        print("profile_kernel: needs Linux with perf and nm on the PATH", file=sys.stderr)
        return 2
    if args.annotate and shutil.which("objdump") is None:
        print("profile_kernel: --annotate needs objdump (binutils) on the PATH", file=sys.stderr)
        return 2
    cache = tempfile.mkdtemp(prefix="profile-numba-")
    os.environ["NUMBA_CACHE_DIR"] = cache  # a fresh cache: the kernel is compiled here, with its symbols
    map_path = f"/tmp/perf-{os.getpid()}.map"
    try:
        return _profile(args, cache, map_path)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
        if os.path.exists(map_path):
            os.remove(map_path)


def _profile(args, cache: str, map_path: str) -> int:
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from study import engine, kernel

    print(f"compiling the kernel in this process ({args.workload}) ...", file=sys.stderr)
    engine.compile_kernel()  # in this process, not in a child: its code and symbols are then at hand
    run = workload(args.workload)
    run()
    library = next(iter(kernel.run_population.overloads.values())).library
    functions = _functions(library)
    with open(map_path, "w") as f:
        for address, (size, name) in sorted(functions.items()):
            f.write(f"{address:x} {size:x} {name}\n")
    data = os.path.join(cache, "perf.data")
    perf = subprocess.Popen(["perf", "record", "-q", "-e", "cpu-clock", "-F", "4000", "-p", str(os.getpid()),
                             "-o", data], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t_end = time.perf_counter() + args.seconds
    n = 0
    try:
        while time.perf_counter() < t_end:
            run()
            n += 1
    finally:
        perf.send_signal(2)
        perf.wait(timeout=60)
    report = subprocess.run(["perf", "report", "-i", data, "--sort", "dso,sym", "--stdio", "-q"],
                            capture_output=True, text=True).stdout
    shares, by_symbol = Counter(), Counter()
    for line in report.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+(.+?)\s+\[[.k]\]\s+(\S+)", line)
        if m:
            share, dso, symbol = float(m.group(1)), m.group(2), m.group(3)
            shares[_group(symbol, dso)] += share
            by_symbol[_short(symbol)] += share
    print(f"\n{args.workload}: {n} passes in {args.seconds:g} s, shares of all samples\n")
    print("| group | share |\n|---|---|")
    for group in (*GROUPS, "other kernel code", "outside the kernel"):
        print(f"| {group} | {shares[group]:.1f} % |")
    print("\n| function | share |\n|---|---|")
    for symbol, share in by_symbol.most_common(12):
        print(f"| `{symbol}` | {share:.1f} % |")
    if args.annotate:
        _annotate(data, functions, args.annotate)
    return 0


def _annotate(data: str, functions: dict, n_functions: int) -> None:
    """The hottest windows of instructions of the ``n_functions`` compiled functions with the most samples."""
    ips = subprocess.run(["perf", "script", "-i", data, "-F", "ip"], capture_output=True, text=True).stdout.split()
    spans = sorted((address, address + size, name) for address, (size, name) in functions.items())
    starts = [a for a, _, _ in spans]
    per_function, per_ip = Counter(), Counter()
    for ip in (int(x, 16) for x in ips):
        i = bisect.bisect_right(starts, ip) - 1
        if i >= 0 and ip < spans[i][1]:
            per_function[i] += 1
            per_ip[ip] += 1
    for i, count in per_function.most_common(n_functions):
        start, end, name = spans[i]
        code = _disassemble(ctypes.string_at(start, end - start), start)
        counts = [per_ip[a] for a, _ in code]
        print(f"\n`{_short(name)}` at {start:#x} ({end - start} bytes): {100 * count / len(ips):.1f} % of all samples")
        windows = []  # the three hottest windows that do not overlap
        for j in sorted(range(0, max(1, len(code) - WINDOW + 1), WINDOW // 4), key=lambda j: -sum(counts[j:j + WINDOW])):
            if len(windows) < 3 and all(abs(j - k) >= WINDOW for k in windows):
                windows.append(j)
        for j in sorted(windows):
            print(f"\n  instructions {j}-{j + WINDOW - 1}: {100 * sum(counts[j:j + WINDOW]) / count:.1f} % of the function's samples")
            for (address, text), c in zip(code[j:j + WINDOW], counts[j:j + WINDOW]):
                print(f"  {c:7d}  {address:x}  {text}")


def _disassemble(code: bytes, address: int) -> list:
    """(address, instruction) of x86-64 machine code loaded at ``address``, by objdump."""
    with tempfile.NamedTemporaryFile(suffix=".bin") as f:
        f.write(code)
        f.flush()
        out = subprocess.run(["objdump", "-D", "-b", "binary", "-mi386:x86-64", f"--adjust-vma={address}",
                              "--no-show-raw-insn", f.name], capture_output=True, text=True).stdout
    lines = (re.match(r"\s*([0-9a-f]+):\s*(.+)", line) for line in out.splitlines())
    return [(int(m.group(1), 16), m.group(2).strip()) for m in lines if m]


if __name__ == "__main__":
    sys.exit(main())
