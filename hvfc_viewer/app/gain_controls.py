"""The panel's gains: one slider per gain, with its unit, its meaning and its default in
its hint, and a line that shows every value in readable numbers with its unit.

K_s, K_v, K_I and k_f span decades (the paper's K_s is 1.2e-4 N m/px^2, its range ends at
2e-3), so their sliders move over log10 of the value: a slider's value is the exponent
(-3.92 for 1.2e-4), marked at each decade, and the gain it sets is the number with the
fewest significant digits within the slider's step around 10**exponent (`nicest`): a drag
lands on 1.2e-4, 34 or 0.7, not on 1.2023e-4, 33.88 or 0.708. f_d and the nullspace
scales are linear. Each slider ends at its documented range (control/law.py GAIN_MAX,
F_D_RANGE); the input funnel holds a browser's value to the slider's range, and the loop's
own check (Gains.make) refuses the rest.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from ..control.law import F_D_RANGE, GAIN_MAX, PAPER_GAINS, Gains

LOG_GAINS = ("K_s", "K_v", "K_I", "k_f")
# [unit] the sliders' lower ends: the documented ranges are (0, max]
LOG_MIN = {"K_s": 1e-5, "K_v": 1.0, "K_I": 1.0, "k_f": 0.1}
LOG_STEP = 0.01  # [decades] a log slider's step
SIGNIFICANT = 3  # digits a gain is shown with
BD_SCALE_MAX = GAIN_MAX["B_d"][0] / PAPER_GAINS["B_d"][0]
KD_SCALE_MAX = GAIN_MAX["K_d"][0] / PAPER_GAINS["K_d"][0]
LABELS = {"K_s": "K_s", "K_v": "K_v", "K_I": "K_I", "k_f": "k_f", "f_d": "f_d [N]",
          "B_d": "B_d scale", "K_d": "K_d scale"}
UNITS = {"K_s": "N m/px²", "K_v": "N s/m", "K_I": "N s/m", "k_f": "", "f_d": "N",
         "B_d": "x the paper's B_d", "K_d": "x the paper's K_d"}
MEANING = {
    "K_s": "vision stiffness: how hard the tip's pixel is pulled to p_d",
    "K_v": "Cartesian damping of the tip",
    "K_I": "extra damping of the tip in the two image directions",
    "k_f": "force gain: how fast |F_e| is driven to f_d along zeta",
    "f_d": "the contact force held along the line of sight zeta",
    "B_d": "nullspace damping of the redundant joints",
    "K_d": "nullspace stiffness towards the rest posture",
}


def round_significant(x: float, digits: int = SIGNIFICANT) -> float:
    """`x` rounded to `digits` significant digits (1.2023e-4 -> 1.2e-4 for 3)."""
    if x == 0 or not math.isfinite(x):
        return x
    return round(x, digits - 1 - math.floor(math.log10(abs(x))))


def nicest(exponent: float, half_step: float = LOG_STEP / 2) -> float:
    """The number with the fewest significant digits in [10**(exponent - half_step),
    10**(exponent + half_step)] (the nearest to 10**exponent of those): a log slider's
    gain at `exponent`."""
    value = 10.0 ** exponent
    lo, hi = 10.0 ** (exponent - half_step), 10.0 ** (exponent + half_step)
    for digits in range(1, 8):
        candidate = round_significant(value, digits)
        if lo <= candidate <= hi:
            return candidate
    return value


def readable(x: float) -> str:
    """A gain as a person reads it: 1.2e-04 -> "1.2e-4", 34.0 -> "34", 0.5 -> "0.5"."""
    if x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e4):
        mantissa, exponent = f"{x:.{SIGNIFICANT - 1}e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{round_significant(x):g}"


def log_range(name: str) -> tuple[float, float]:
    """A log slider's ends [decades]: on its step's grid, inside the gain's range."""
    lo, hi = math.log10(LOG_MIN[name]), math.log10(float(GAIN_MAX[name]))
    return (math.ceil(round(lo / LOG_STEP, 6)) * LOG_STEP,
            math.floor(round(hi / LOG_STEP, 6)) * LOG_STEP)


def _decade_marks(lo: float, hi: float) -> tuple[tuple[float, str], ...]:
    """A log slider's marks: each decade between lo and hi, labelled with its value."""
    first, last = math.ceil(math.log10(lo) - 1e-9), math.floor(math.log10(hi) + 1e-9)
    return tuple((float(k), readable(10.0 ** k)) for k in range(first, last + 1))


class GainControls:
    """The gain sliders (`sliders`, by gain name) and the line of their values (`values`).
    `change(name)` is what a slider's value sets; `show(gains, f_d)` puts the sliders and
    the line at those values."""

    def __init__(self, gui: viser.GuiApi, defaults: Gains, f_d_default: float) -> None:
        # name -> (a slider value `show` put, the exact change it stands for)
        self._exact: dict[str, tuple[float, dict]] = {}
        self.values = gui.add_markdown(self.values_text(defaults, f_d_default))
        self.sliders: dict[str, viser.GuiSliderHandle] = {}
        for name in LOG_GAINS:
            lo, hi = log_range(name)
            value = self._gain(defaults, name)
            self.sliders[name] = gui.add_slider(
                LABELS[name], lo, hi, LOG_STEP, self.slider_value(name, defaults, f_d_default),
                marks=_decade_marks(LOG_MIN[name], float(GAIN_MAX[name])),
                hint=self.hint(name, value, log=True))
        self.sliders["f_d"] = gui.add_slider(LABELS["f_d"], *F_D_RANGE, 0.5, float(f_d_default),
                                             hint=self.hint("f_d", f_d_default))
        for name, top in (("B_d", BD_SCALE_MAX), ("K_d", KD_SCALE_MAX)):
            scale = self._gain(defaults, name)
            self.sliders[name] = gui.add_slider(LABELS[name], 0.1, top, 0.05, scale,
                                                hint=self.hint(name, scale))
        self._remember(defaults, f_d_default)

    @staticmethod
    def hint(name: str, default: float, log: bool = False) -> str:
        """The slider's one-line hint: the gain, its unit, its meaning, its default."""
        unit = UNITS[name]
        shown = f" ({unit})" if unit.startswith("x") else f" [{unit}]" if unit else ""
        scale = (f" Log scale: the slider is log10 {name} (-4 is 1e-4); the line above "
                 f"shows the value." if log else "")
        return f"{name}{shown}: {MEANING[name]}. Default {readable(default)}.{scale}"

    @staticmethod
    def _gain(gains: Gains, name: str) -> float:
        """The slider's quantity of `gains`: the first entry of a diagonal; B_d and K_d
        as multiples of the paper's."""
        if name in ("B_d", "K_d"):
            return float(getattr(gains, name)[0] / PAPER_GAINS[name][0])
        return float(np.atleast_1d(getattr(gains, name))[0])

    @staticmethod
    def values_text(gains: Gains, f_d: float) -> str:
        """The gains' values, readable and with their units, on one or two lines."""
        parts = []
        for name in ("K_s", "K_v", "K_I", "k_f", "f_d", "B_d", "K_d"):
            value = f_d if name == "f_d" else GainControls._gain(gains, name)
            unit = UNITS[name] if not UNITS[name].startswith("x") else "x"
            parts.append(f"{name} **{readable(value)}**" + (f" {unit}" if unit else ""))
        return "<span style='font-size:12px'>" + " · ".join(parts) + "</span>"

    def change(self, name: str) -> dict:
        """What slider `name`'s value sets: {"f_d": N}, or a change of the gains
        (`Gains.replace`). A slider at the value `show` put it at sets the gains shown
        exactly (a scenario's diagonal, a gain off the slider's grid)."""
        x = float(self.sliders[name].value)
        exact = self._exact.get(name)
        if exact is not None and exact[0] == x:
            return dict(exact[1])
        if name == "f_d":
            return {"f_d": x}
        if name in ("B_d", "K_d"):
            return {name: np.array(PAPER_GAINS[name]) * x}
        value = min(max(nicest(x), LOG_MIN[name]), float(GAIN_MAX[name]))
        return {"k_f": value} if name == "k_f" else {name: np.full(3, value)}

    def _remember(self, gains: Gains, f_d: float) -> None:
        """The sliders now show `gains` and `f_d`: at those values they set these."""
        for name in self.sliders:
            exact = {"f_d": float(f_d)} if name == "f_d" else {name: getattr(gains, name)}
            self._exact[name] = (self.slider_value(name, gains, f_d), exact)

    def slider_value(self, name: str, gains: Gains, f_d: float) -> float:
        """The slider value that shows `gains`' (or f_d's) quantity `name`: for a log
        slider the grid's point nearest log10 of the gain (its box shows -3.92, not
        -3.9208188; the gain stays exact: `show`)."""
        if name == "f_d":
            return float(f_d)
        value = self._gain(gains, name)
        if name not in LOG_GAINS:
            return value
        lo, hi = log_range(name)
        x = round(round(math.log10(value) / LOG_STEP) * LOG_STEP, 6)
        return min(max(x, lo), hi)  # (a scenario's gain beyond the slider: at its end)

    def show(self, gains: Gains, f_d: float) -> None:
        """Put the sliders at `gains` and `f_d` (the gains they set are these exactly)."""
        self._remember(gains, f_d)
        for name, slider in self.sliders.items():
            slider.value = self._exact[name][0]
        self.show_values(gains, f_d)

    def show_values(self, gains: Gains, f_d: float) -> None:
        self.values.content = self.values_text(gains, f_d)
