"""Studies on the fast path and the virtual bench: `bench simulate`, `bench design` (the paper's
rate design), `bench study` (the paper's tables, Monte Carlo), `bench chaos` (fault schedules
against the record's invariants), over one job engine (a process pool or Dask)."""
