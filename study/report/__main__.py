"""``python -m study.report STAGE ...``: the stages that ``make report`` runs.

    paper-gains --model M --out report/tables
    tables      --model M --results results/report --out report/tables
    figures     --model M --results results/report --tables report/tables --out report/figures
    beyond      --model M --results results/report --tables report/tables --figures report/figures --out report/tables
                [--workers N]
    ledger      --model M --tables report/tables --out report/tables
    document    --model M --results results/report --tables report/tables --figures report/figures --out report

Errors end with one line on standard error, as in ``backlash-study``
(:mod:`study.errors`): status 2 for bad input (a bad option, a missing
campaign or table, a bad model file, an output folder that cannot be
written), 1 for a failure of the tool; ``BACKLASH_STUDY_DEBUG=1`` prints the
traceback. Files already written stay as they were (every file is replaced
atomically).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..atomic import check_folder
from ..cli import OneLineParser
from ..errors import StudyError, run_guarded
from ..model_spec import load_model

PROG = "python -m study.report"


# each stage's folders (all required but --model), in the order of the module docstring
_FOLDERS = {
    "results": "the campaigns' folder (make report: results/report)",
    "tables": "the folder of the report's tables (make report: report/tables)",
    "figures": "the folder of the report's figures (make report: report/figures)",
    "out": "where this stage writes (created)",
}
STAGES = {  # stage: (help, its folders)
    "paper-gains": ("Table 3's gains under every reading; the consistency and engine-check tables", ("out",)),
    "tables": ("campaign results -> report tables (CSV)", ("results", "out")),
    "figures": ("tables -> figures (PNG and SVG)", ("results", "tables", "out")),
    "beyond": ("limit cycles, robustness, robust tuning, load step -> beyond_* tables and figures",
               ("results", "tables", "figures", "out")),
    "ledger": ("the tables and beyond_limit_cycles.csv -> the claim ledger (ledger.csv)", ("tables", "out")),
    "document": ("every table and figure -> report.md, report.html", ("results", "tables", "figures", "out")),
}


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description=__doc__.splitlines()[0].replace("``", ""))
    sub = p.add_subparsers(dest="stage", required=True, parser_class=OneLineParser)
    for stage, (helptext, folders) in STAGES.items():
        s = sub.add_parser(stage, help=helptext, description=helptext)
        s.add_argument("--model", default=None, help="model file (default models/paper.toml)")
        for name in folders:
            s.add_argument(f"--{name}", required=True, metavar="FOLDER", help=f"{_FOLDERS[name]} (required)")
        if stage == "beyond":
            s.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    return p


def _run(args) -> int:
    if args.out.strip() == "":
        raise StudyError("--out is empty; name the output folder")
    out = check_folder(args.out)  # before any work; the stage creates it when it writes
    model = load_model(args.model)
    if args.stage == "paper-gains":
        from ..atomic import atomic_write
        from .paper_gains import consistency_table, engine_check_table, paper_gains_table

        tables = [(name, table(model)) for name, table in (("paper_gains", paper_gains_table),
                  ("consistency", consistency_table), ("engine_check", engine_check_table))]
        for name, df in tables:
            atomic_write(out / f"{name}.csv", lambda tmp, df=df: df.to_csv(tmp, index=False), make_dirs=True)
    elif args.stage == "tables":
        from .tables import build_tables

        build_tables(model, Path(args.results), out)
    elif args.stage == "figures":
        from .figures import build_figures

        build_figures(model, Path(args.results), Path(args.tables), out)
    elif args.stage == "beyond":
        from ..workers import check_workers
        from .beyond import FULL, build_beyond

        check_workers(args.workers)
        build_beyond(model, Path(args.results), Path(args.tables), out, check_folder(args.figures),
                     FULL.replace(workers=args.workers))
    elif args.stage == "ledger":
        from .tables import build_ledger

        build_ledger(model, Path(args.tables), out)
    elif args.stage == "document":
        from .document import build_document

        build_document(model, Path(args.results), Path(args.tables), Path(args.figures), out)
    return 0


def main(argv=None) -> int:
    """Run one stage; returns the exit status (0, 2 bad input, 1 a failure of the tool)."""
    argv = sys.argv[1:] if argv is None else list(argv)

    def run() -> int:
        args = _parser().parse_args(argv)
        try:
            return _run(args)
        except FileNotFoundError as exc:
            raise StudyError(f"{args.stage}: missing input {exc.filename}; run `make report` "
                             "(it builds the stages in order)") from None
        except StudyError as exc:
            raise StudyError(f"{args.stage}: {exc}") from None

    return run_guarded(PROG, run, debug="--debug" in argv)


if __name__ == "__main__":
    sys.exit(main())
