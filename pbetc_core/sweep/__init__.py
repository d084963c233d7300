"""Design-space sweeps: ``pbetc sweep SPEC`` runs the product of parameter axes, one closed loop per cell.

One concern per module: :mod:`.spec` parses and validates the YAML spec, :mod:`.cells`
resolves it into cells (a full config each, keyed by a hash), :mod:`.run` turns one
cell into one result row (:meth:`Config.scenario` and :func:`pbetc_core.simulate.simulate`),
:mod:`.store` keeps the rows crash-safe and writes the Parquet table, :mod:`.executors`
runs cells in this process, on a local process pool or on a Dask cluster,
:mod:`.sweep` ties them together and :mod:`.plots` draws the figures.

numpy/scipy only at import time; pyarrow, pandas and dask (the ``sweep`` extra) are imported
where they are used, with an error naming the extra when they are missing.
"""
from __future__ import annotations

from .cells import Cell, resolve_cells
from .extras import MissingExtra
from .spec import SpecError, SweepSpec, load_spec, parse_spec
from .sweep import SweepSummary, run_sweep

__all__ = ["Cell", "resolve_cells", "MissingExtra", "SpecError", "SweepSpec", "load_spec", "parse_spec",
           "SweepSummary", "run_sweep"]
