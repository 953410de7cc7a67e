"""The run's log: one row of floats per 1 kHz tick, in one preallocated buffer.

Columns (`LOG_FIELDS`, name -> width): the state and measurements the controller used
(`F_e`, `tau_e` are what it read, after the sensor models; `F_e_true`, `tau_e_true` the
simulator's exact values), its references and outputs (`tau_cmd` the law's torque, eq. 8,
with K_s scaled by the vision weight `w`; `tau` the torque sent, after the hold force, the
safety layer and the guard), `safety` (a bitmask of the limits that acted, bit k =
`control.layout.LIMIT_*`, and bit `N_LIMITS` set while a safe stop is latched), the
simulator's truth of the marker's `contact` with the surface and of any other part of the
robot touching the world (`link_contact`), and the surface's displacement
`surface_offset`.
"""

from __future__ import annotations

import numpy as np

LOG_FIELDS = {  # name -> width per step
    "t": 1, "q": 7, "dq": 7, "p_meas": 2, "p_true": 2, "p_d": 2, "F_e": 3, "F_d": 3,
    "tau_e": 7, "tau_cmd": 7, "tau": 7, "zeta": 3, "V": 1, "f_d_ref": 1, "tau_h": 7,
    "contact": 1, "w": 1, "safety": 1, "F_e_true": 3, "tau_e_true": 7, "surface_offset": 3,
    "link_contact": 1,
}


def _columns() -> dict[str, slice]:
    cols, c = {}, 0
    for k, w in LOG_FIELDS.items():
        cols[k] = slice(c, c + w)
        c += w
    return cols


LOG_COLUMNS = _columns()  # name -> its columns in a log row
ROW_WIDTH = sum(LOG_FIELDS.values())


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
