"""The run's log: one row of floats per 1 kHz tick, in one preallocated buffer.

A row is a `control.records.LOG_ROW` record (its fields and their meaning are defined
there, once): the compiled step writes the controller's fields by name, the loop the
others. `LOG_FIELDS` (name -> width) and `LOG_COLUMNS` (name -> its columns) derive from it.
"""

from __future__ import annotations

import numpy as np

from ..control.records import LOG_ROW, size, span

LOG_FIELDS = {name: int(np.prod(LOG_ROW.fields[name][0].shape, dtype=int))
              for name in LOG_ROW.names}  # name -> width per step
LOG_COLUMNS = {name: span(LOG_ROW, name)[0] for name in LOG_ROW.names}  # its columns
ROW_WIDTH = size(LOG_ROW)


def csv_header() -> list[str]:
    """log.csv's column names: a field of width 1 by its name, else name_0, name_1, ..."""
    names = []
    for k, c in LOG_COLUMNS.items():
        w = c.stop - c.start
        names += [k] if w == 1 else [f"{k}_{j}" for j in range(w)]
    return names


def column(name: str) -> slice | int:
    """A field's columns in a row: an index for a field of width 1, else a slice."""
    c = LOG_COLUMNS[name]
    return c.start if c.stop - c.start == 1 else c


class Log:
    """One preallocated 2D buffer, a row per step (columns: LOG_COLUMNS); sim/record.py
    writes it."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self.rows = np.full((max(1, capacity), ROW_WIDTH), np.nan)

    def next_row(self) -> np.ndarray:
        """The row of the next step, to be written in place (every column); grows when full."""
        i = self.n
        if i >= len(self.rows):
            self.rows = np.concatenate([self.rows, np.full_like(self.rows, np.nan)])
        self.n = i + 1
        return self.rows[i]

    def arrays(self) -> dict[str, np.ndarray]:
        """Each field's logged steps: (n,) for width 1, else (n, width) (views)."""
        return split_rows(self.rows[: self.n])

    def rows_since(self, start: int) -> np.ndarray:
        """A copy of the rows logged from row `start` on (what a streaming writer has not
        had yet)."""
        return self.rows[start: self.n].copy()


def split_rows(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Each field's columns of `rows` (n, ROW_WIDTH), as `Log.arrays` gives them."""
    return {k: (rows[:, c.start] if c.stop - c.start == 1 else rows[:, c])
            for k, c in LOG_COLUMNS.items()}
