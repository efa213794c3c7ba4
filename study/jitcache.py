"""numba's compiler with a cache that follows every source a compiled function depends on.

numba keys a cached function by its own source file only (numba#1833, stated in
numba's documentation): a kernel cached before an edit of a module it calls
into (``accumulator``) or takes a constant from (``discretise``) keeps running
the old code, and a campaign would store that old code's results under the new
code's hash. So each module compiled here keeps its cache in a folder named
after a hash of its source and of every module of this package it imports,
directly or not:

``<base>/backlash-study-<module>-<hash>/``

where ``<base>`` is ``NUMBA_CACHE_DIR`` (``numba.config.CACHE_DIR``) when set,
else the user's cache folder (``~/.cache/backlash-study`` on Linux), else the
temporary folder. numba's own choice of folder is restored after each
decoration, so other numba code in the process is not affected. A changed
source gets a new folder (the first run compiles again); the folders of older
versions are pruned to the :data:`KEEP_VERSIONS` used last.

Importing this module also makes two of numba's compile passes faster, with
the same result: its inliner (``inline="always"``, which the kernel's pieces
use; :func:`_faster_inlining`) and its SSA reconstruction (:func:`_faster_ssa`).
``bench/bench_compile.py`` times the kernel's first compile with and without
them. ``BACKLASH_STUDY_NUMBA_MENDS=plain`` in the environment leaves numba as
it ships.

Examples
--------
>>> from study.jitcache import njit
>>> @njit(nogil=True)
... def twice(x):
...     return 2.0 * x
"""

from __future__ import annotations

import collections
import contextlib
import copy
import hashlib
import os
import re
import shutil
import tempfile
import types
from functools import cache
from pathlib import Path

import numba as nb
from numba.core import errors as numba_errors
from numba.core import inline_closurecall, ir, ssa
from numba.core.analysis import compute_cfg_from_blocks
from numba.misc.appdirs import AppDirs

PACKAGE = Path(__file__).resolve().parent
KEEP_VERSIONS = 4  # cache folders kept per module: this version and the three used before it
MENDS_ENV = "BACKLASH_STUDY_NUMBA_MENDS"  # "plain": numba's own inliner and SSA pass (_faster_inlining, _faster_ssa)
_COMPILES_KEPT = 8  # compiles (nested ones included) whose inlined IR the inliner keeps (_faster_inlining)
_IMPORT = re.compile(r"^\s*from \.(\w+) import|^\s*from \. import ([\w, ]+)", re.M)


def njit(**options):
    """``numba.njit(cache=True, **options)``, its cache in this version's folder (module docstring)."""
    def decorate(func):
        with _cache_dir(cache_folder(func.__module__.rpartition(".")[2])):
            return nb.njit(cache=True, **options)(func)
    return decorate


@cache
def source_key(module: str, package: Path = PACKAGE) -> str:
    """Hash (16 hex digits) of ``module``'s source and of the modules of ``package`` it imports, directly or
    not (a relative import anywhere in a file counts, even inside a function: a spare one only costs a
    compile)."""
    return hashlib.sha256(b"".join(name.encode() + b"\0" + (package / f"{name}.py").read_bytes()
                                   for name in sorted(_dependencies(module, package)))).hexdigest()[:16]


def _dependencies(module: str, package: Path) -> set[str]:
    seen, todo = set(), [module]
    while todo:
        name = todo.pop()
        if name in seen or not (package / f"{name}.py").is_file():
            continue
        seen.add(name)
        for direct, listed in _IMPORT.findall((package / f"{name}.py").read_text()):
            todo.extend([direct] if direct else [n.strip() for n in listed.split(",")])
    return seen


@cache
def cache_folder(module: str) -> str:
    """The folder that holds ``module``'s compiled functions for this version of its sources (created)."""
    name = f"backlash-study-{module}-{source_key(module)}"
    for base in _bases():
        folder = os.path.join(base, name)
        try:
            created = not os.path.isdir(folder)
            os.makedirs(folder, exist_ok=True)
            os.utime(folder)  # marks it used, for the pruning
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            if created:
                _prune(base, f"backlash-study-{module}-", keep=name)
            return folder
    raise OSError(f"no writable folder for numba's cache (tried {', '.join(_bases())}); set NUMBA_CACHE_DIR")


def _bases() -> list[str]:
    chosen = [nb.config.CACHE_DIR] if nb.config.CACHE_DIR else []
    return chosen + [AppDirs("backlash-study", appauthor=False).user_cache_dir,
                     os.path.join(tempfile.gettempdir(), f"backlash-study-{os.getuid() if hasattr(os, 'getuid') else 0}")]


def _prune(base: str, prefix: str, keep: str) -> None:
    """Remove the folders of older versions of one module but the ``KEEP_VERSIONS - 1`` used last."""
    with contextlib.suppress(OSError):
        old = [e for e in os.scandir(base) if e.name.startswith(prefix) and e.name != keep and e.is_dir()]
        old.sort(key=lambda e: e.stat().st_mtime, reverse=True)
        for entry in old[KEEP_VERSIONS - 1:]:
            shutil.rmtree(entry.path, ignore_errors=True)


@contextlib.contextmanager
def _cache_dir(folder: str):
    """numba's cache folder set to ``folder`` while a function is decorated (its cache locator is chosen then)."""
    before = nb.config.CACHE_DIR
    nb.config.CACHE_DIR = folder
    try:
        yield
    finally:
        nb.config.CACHE_DIR = before


# --------------------------------------------------------------------------
# numba's inliner, made faster with the same result


def _faster_inlining() -> bool:
    """Mend two costs of numba's inliner that grow with the inlined code (numba 0.68, ``InlineWorker``); returns
    whether it was applied.

    - ``inline_ir`` deep-copies a callee's IR block by block, each with a memo of its own, so the callee's
      scope (every variable) is copied once per block, twice per call site: 127 of the 291 s of a profiled
      first compile. Here one memo serves all the copies of one call site, so each object is copied once
      there (the copies are then as before: the callee's blocks share one scope).
    - ``inline_function`` rebuilds the callee's IR from its bytecode at each call site, its own inlining
      included. Here the IR is built once per callee and compile (numba's flags object), and each call site
      inlines a copy of it, as before.

    The compiled code is the same (the kernel's results keep their bits; tests/test_jitcache.py). Another
    numba, or :data:`MENDS_ENV` set to ``plain``, is left as it is.
    """
    worker = getattr(inline_closurecall, "InlineWorker", None)
    if not _may_mend() or worker is None or getattr(worker, "_study_faster", False):
        return False
    copies = []  # the memo of the call site being inlined
    inline_ir = worker.inline_ir

    def deepcopy(x, memo=None):
        return copy.deepcopy(x, copies[-1] if memo is None and copies else memo)

    def shared_copies(self, *args, **kwargs):
        copies.append({})
        try:
            return inline_ir(self, *args, **kwargs)
        finally:
            copies.pop()

    built = collections.OrderedDict()  # id of numba's flags of a compile -> (the flags, {function: untyped IR})

    def inline_function(self, caller_ir, block, i, function, arg_typs=None):
        flags, irs = built.get(id(self.flags), (None, None))
        if flags is not self.flags:  # a new compile (kept with its flags, so that their id stays theirs)
            flags, irs = built[id(self.flags)] = (self.flags, {})
            while len(built) > _COMPILES_KEPT:
                built.popitem(last=False)
        if function in irs:
            self.flags.enable_ssa = False  # as run_untyped_passes leaves it
        else:
            irs[function] = self.run_untyped_passes(function)
        return self.inline_ir(caller_ir, block, i, irs[function], function.__code__.co_freevars, arg_typs=arg_typs)

    inline_closurecall.copy = types.SimpleNamespace(deepcopy=deepcopy, copy=copy.copy)  # the module's use of copy
    worker.inline_ir, worker.inline_function, worker._study_faster = shared_copies, inline_function, True
    return True


def _may_mend() -> bool:
    """Under the pinned numba (0.68), unless :data:`MENDS_ENV` asks for numba as it ships."""
    return nb.__version__.startswith("0.68.") and os.environ.get(MENDS_ENV, "").strip().lower() != "plain"


def _faster_ssa() -> bool:
    """Mend a cost of numba's SSA reconstruction that grows with the function's size times its reassigned
    variables (numba 0.68, ``numba.core.ssa._run_ssa``); returns whether it was applied.

    For each variable assigned more than once (hundreds in the inlined full step), numba rewrites every
    block of the function twice, statement by statement (``_fresh_vars``, then ``_fix_ssa_vars``), though
    only the blocks where that variable appears can change: 7 s of the full step's compile. Here the
    blocks where each variable appears are found once, and only those are rewritten; each of the others
    becomes a new block with the same statements, which is what numba's rewrite gives it. The rewritten
    blocks see the same states in the same order, so the variables get the same new names and the IR is
    the same (tests/test_jitcache.py compares it statement by statement).
    """
    if not _may_mend() or getattr(ssa, "_study_faster", False):
        return False
    run_block_rewrite, numba_run_ssa = ssa._run_block_rewrite, ssa._run_ssa
    appears = []  # the labels where the variable being fixed appears

    def block_rewrite(blocks, states, handler):
        if not appears:
            return run_block_rewrite(blocks, states, handler)
        labels, out = appears[-1], {}
        for label, blk in blocks.items():
            if label in labels:
                out.update(run_block_rewrite({label: blk}, states, handler))
            else:
                out[label] = ir.Block(scope=blk.scope, loc=blk.loc)
                out[label].body = list(blk.body)
        return out

    def run_ssa(blocks):  # numba's _run_ssa, each violator's rewrites given the blocks where it appears
        if not blocks:
            return {}
        cfg = compute_cfg_from_blocks(blocks)
        df_plus = ssa._iterated_domfronts(cfg)
        violators = ssa._find_defs_violators(blocks, cfg)
        cache_list_vars = ssa._CacheListVars()
        where = collections.defaultdict(set)
        for label, blk in (blocks.items() if violators else ()):
            for stmt in blk.body:
                for var in cache_list_vars.get(stmt):
                    where[var.name].add(label)
        for varname in violators:
            appears.append(where[varname])
            try:
                blocks, defmap = ssa._fresh_vars(blocks, varname)
                blocks = ssa._fix_ssa_vars(blocks, varname, defmap, cfg, df_plus, cache_list_vars)
            finally:
                appears.pop()
        if compute_cfg_from_blocks(blocks) != cfg:
            raise numba_errors.CompilerError("CFG mutated in SSA pass")
        return blocks

    run_ssa.numba_own = numba_run_ssa  # numba's, for the comparison (it rewrites every block: appears is empty)
    ssa._run_block_rewrite, ssa._run_ssa, ssa._study_faster = block_rewrite, run_ssa, True
    return True


_faster_inlining()
_faster_ssa()
