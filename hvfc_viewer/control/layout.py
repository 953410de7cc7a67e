"""What the compiled controller's wing agrees on that is not a record's field: numba's
options, the laws' ids, the safety layer's limits and the safe stop's reasons.

The records themselves (the parameters, the state, a tick's inputs and the law's terms,
the log's row) are named fields of `records.py`.
"""

from __future__ import annotations

NQ = 7  # the arm's joints

# numba's options for every kernel of this wing, and the array types of their signatures
# ('A' layout: any strides)
KERNEL_OPTS = dict(cache=True, nogil=True, error_model="numpy")
A1, A2 = "float64[:]", "float64[:, :]"

# The limits (bit k of the safety state's `active`, its counter `held[k]`) and the safe
# stop's reasons.
(LIMIT_TORQUE, LIMIT_FORCE, LIMIT_TIP_SPEED, LIMIT_JOINT_SPEED, LIMIT_JOINT_POSITION,
 LIMIT_REFUSED, N_LIMITS) = range(7)
LEAK = 0.1  # a limit's held count falls by this for each tick it does not act
OVERSPEED = 1.5  # a joint this many times faster than its speed limit stops at once
REASON_NONE, REASON_NON_FINITE = 0, 1  # then 2 + LIMIT_k: that limit held too long
REASON_OVERSPEED = 2 + N_LIMITS
REASON_UNSTABLE = REASON_OVERSPEED + 1  # the plant's physics failed (rig/plant.py)
REASON_LAW_ERROR = REASON_UNSTABLE + 1  # a user's law raised (sim/controller.py)
REASONS = ("none", "non-finite state", "torque limit held", "force bound held",
           "tool-tip speed limit held", "joint speed limit held",
           "joint position limit held", "non-finite commands held",
           "a joint at 1.5 times its speed limit", "simulation unstable", "the law raised")

# The laws, by their id in the compiled step (the parameters' `law`), and their names
LAW_HVFC, LAW_PVFC, LAW_EXTENDED = 0, 1, 2
LAW_NAMES = ("hvfc", "pvfc", "extended")
