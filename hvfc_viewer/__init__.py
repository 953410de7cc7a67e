"""hvfc_viewer: hybrid vision-force control with nullspace compliance for a simulated
Franka Panda, headless (`hvfc run`) and in the browser (`hvfc serve`, `server.py`)."""

import os

# MuJoCo's offscreen renderer: EGL works without a display (Mesa llvmpipe on the CPU).
os.environ.setdefault("MUJOCO_GL", "egl")
