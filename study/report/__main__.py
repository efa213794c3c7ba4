"""``python -m study.report STAGE ...``: the stages that ``make report`` runs.

    paper-gains --model M --out report/tables
    tables      --model M --results results/report --out report/tables
    figures     --model M --results results/report --tables report/tables --out report/figures
    document    --model M --results results/report --tables report/tables --figures report/figures --out report

Errors (a missing campaign, a bad model file) end with one line on standard
error and status 2; files already written stay as they were (every file is
replaced atomically).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import StudyError
from ..model_spec import load_model


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m study.report", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="stage", required=True)
    s = sub.add_parser("paper-gains", help="Table 3's gains under every reading; the consistency table")
    s.add_argument("--model", default=None)
    s.add_argument("--out", required=True)
    s = sub.add_parser("tables", help="campaign results -> report tables (CSV)")
    s.add_argument("--model", default=None)
    s.add_argument("--results", required=True)
    s.add_argument("--out", required=True)
    for name, helptext in (("figures", "tables -> figures (PNG and SVG)"), ("document", "-> report.md, report.html")):
        s = sub.add_parser(name, help=helptext)
        s.add_argument("--model", default=None)
        s.add_argument("--results", required=True)
        s.add_argument("--tables", required=True)
        if name == "document":
            s.add_argument("--figures", required=True)
        s.add_argument("--out", required=True)
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        model = load_model(args.model)
        if args.stage == "paper-gains":
            from ..atomic import atomic_write
            from .paper_gains import consistency_table, engine_check_table, paper_gains_table

            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            for name, df in (("paper_gains", paper_gains_table(model)), ("consistency", consistency_table(model)),
                             ("engine_check", engine_check_table(model))):
                atomic_write(out / f"{name}.csv", lambda tmp, df=df: df.to_csv(tmp, index=False))
        elif args.stage == "tables":
            from .tables import build_tables

            build_tables(model, Path(args.results), Path(args.out))
        elif args.stage == "figures":
            from .figures import build_figures

            build_figures(model, Path(args.results), Path(args.tables), Path(args.out))
        elif args.stage == "document":
            from .document import build_document

            build_document(model, Path(args.results), Path(args.tables), Path(args.figures), Path(args.out))
    except StudyError as exc:
        print(f"study.report {args.stage}: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"study.report {args.stage}: error: missing input {exc.filename}; run `make report` "
              "(it builds the stages in order)", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
