"""The report's stages: campaign results -> tables -> figures -> report.

Kept apart from the engine's modules (``study/*.py``): the campaigns' run
hashes cover the engine's source only, so editing a table or a figure never
invalidates the expensive GA runs.

Stages (each a pure function of files on disk, run by ``python -m study.report``)::

    paper_gains   Table 3's gains under every reading; the consistency check
    tables        campaign results -> report/tables/*.csv (ledger first)
    figures       tables and simulations -> report/figures/*.png, *.svg
    document      tables and figures -> report/report.md, report/report.html
"""
