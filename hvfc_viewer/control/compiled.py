"""The compiled controller's face for the loop: its entry points and the records they take.

The loop's wing (sim/controller.py) calls the controller through this module only; the
kernels behind it (kernels.py, step.py, and the kernels of safety.py and extended.py) are
this wing's own, and an import-linter contract keeps them so (pyproject.toml).

Each entry point takes the model terms (J, M, C, dJ, g, x) and the state (q, dq) as plain
arrays, and flat float64 buffers of the records of `records.py`:

- `controller_step(J, M, C, dJ, g, x, q, dq, tick, params, state, row)`: one tick of a
  built-in law, with its references, the safety layer and the guard; the log row's
  controller fields; returns whether the guard refused a non-finite command;
- `prepare_law(J, x, dq, tick, params, state, inputs)` and
  `finish_law(J, M, C, g, x, q, dq, tick, params, state, row)`: the same tick around a
  user's law (control/api.py): its references before, its torque (`tick.law.tau`) through
  the same safety layer, guard and log after;
- `simulated_step(J, M, C, dJ, g, x, q, dq, sensordata, ft_xmat, controller, row)`: a
  built-in law's tick on the simulated plant with ideal sensors, its F_e read off MjData's
  wrist sensor and the row's truth columns written in the same call; the three records in
  one CONTROLLER buffer.
"""

from __future__ import annotations

from .records import CONTROLLER, CONTROLLER_PARAMS, LOG_ROW, STEP_STATE, TICK
from .step import controller_step, finish_law, prepare_law, simulated_step

__all__ = ["CONTROLLER", "CONTROLLER_PARAMS", "LOG_ROW", "STEP_STATE", "TICK",
           "controller_step", "finish_law", "prepare_law", "simulated_step"]
