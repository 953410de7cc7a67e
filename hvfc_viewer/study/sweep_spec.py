"""Sweep spec files: TOML -> the validated list of cases a sweep runs.

A spec names a base scenario and how each case departs from it:

    base = "default"                 # a scenario file (relative to the spec) or a shipped name
    laws = ["hvfc", "pvfc"]          # each case runs once per law
    vision = "project"               # or "render"
    duration = 10.0                  # [s] simulated, per run (default: the base's)

    [set]                            # dotted scenario keys, the same in every case
    "surface.rpy_deg" = [0, 0, 0]
    [grid]                           # dotted keys -> lists of values: their Cartesian product
    "surface.rpy_deg.0" = [-40, 0, 40]
    [random]                         # n uniform draws, each key within [low, high]
    n = 20                           # (vectors: element-wise)
    seed = 1
    "controller.K_s" = {low = 6e-5, high = 2.4e-4}

A dotted key addresses the scenario's TOML document: `table.key` (e.g. `force.f_d`), a
top-level key (`duration`, `seed`), and a trailing integer one element of a list
(`surface.rpy_deg.1` is the pitch). With both [grid] and [random], every grid point is
combined with each of the n draws (the same draws for every point).

Every case is checked when the spec is read, before any runs, as a run would be at its
start (`sweep_checks.StartChecks`). A bad key or value raises `ConfigError` naming the spec
entry and the value. A valid case that the rig cannot start (a tilted surface through the
hand at q0, a target pixel whose ray misses the surface: the edge of the map) is marked
`refused` with the rig's reason; it is not run, and results.csv says so. A spec whose every
case is refused raises `ConfigError`.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import pathlib
from dataclasses import dataclass

import numpy as np
import tomllib

from ..control.api import LawError
from ..control.laws import BUILTIN_LAWS, resolve_law
from ..errors import ConfigError
from ..paths import ASSETS_DIR
from ..rig.scene import number
from ..sim.loop import VISION_MODES
from ..sim.scenario import shipped_scenarios
from .sweep_checks import StartChecks

BUILTIN = tuple(BUILTIN_LAWS)
SPEC_KEYS = ("base", "laws", "vision", "duration", "set", "grid", "random")
SWEEPS_DIR = ASSETS_DIR / "sweeps"  # the shipped specs: slopes, gains, friction
SUCCESS_PIXEL_PX = 1.0  # [px] a run succeeds with a final pixel error below this,
SUCCESS_FORCE_N = 0.3  # [N] a final force error below this, not diverged, no safety stop


@dataclass(frozen=True)
class Case:
    """One scenario of a sweep (it runs once per law)."""

    index: int  # position in the spec's case order
    case_id: str  # stable: a hash of the scenario document and the vision mode
    params: dict  # the varying keys' values, flattened: column name -> scalar
    doc: dict  # the full scenario TOML document of this case
    refused: str | None = None  # why the rig cannot start it (it is not run), or None


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec: what every run needs, and the cases in order."""

    path: pathlib.Path
    base: pathlib.Path  # the base scenario's file
    laws: tuple[str, ...]
    vision: str
    fixed: dict  # [set] (and duration): dotted key -> value
    grid_keys: tuple[str, ...]
    random_keys: tuple[str, ...]
    param_columns: tuple[str, ...]  # the varying keys, flattened (vectors: key.0, key.1, ...)
    cases: tuple[Case, ...]

    @property
    def grid_values(self) -> dict[str, list]:
        """Each grid key's values, in the spec's order (from the cases)."""
        out: dict[str, list] = {k: [] for k in self.grid_keys}
        for case in self.cases:
            for k in self.grid_keys:
                v = lookup(case.doc, k)
                if v not in out[k]:
                    out[k].append(v)
        return out


# -- dotted keys on a TOML document -------------------------------------------------------
def _split(key: str) -> list[str | int]:
    parts = key.split(".")
    if not key or any(p == "" for p in parts):
        raise ConfigError(f"{key!r}: not a dotted scenario key (e.g. \"surface.friction\")")
    return [int(p) if p.isdigit() else p for p in parts]


def lookup(doc: dict, key: str):
    """The value at the dotted `key` of the scenario document `doc`."""
    node = doc
    for part in _split(key):
        node = node[part]
    return node


def apply_key(doc: dict, key: str, value) -> None:
    """Set the dotted `key` of the scenario document `doc` to `value` (in place).

    Missing tables are created; an integer part indexes a list that must already be
    there (set the whole vector in [set] first). Errors name the key."""
    parts = _split(key)
    if isinstance(parts[0], int):
        raise ConfigError(f"{key!r}: must start with a table or key name")
    node = doc
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        here = ".".join(str(p) for p in parts[: i + 1])
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise ConfigError(f"{key!r}: {here} is not an element of a list")
            node = node[part]
            continue
        if not isinstance(node, dict):
            raise ConfigError(f"{key!r}: {here} is inside a value, not a table")
        if part not in node:
            if isinstance(nxt, int):
                raise ConfigError(f"{key!r}: the base scenario has no {here} to index; set "
                                  f"the whole vector in [set] (e.g. \"{here}\" = [...])")
            node[part] = {}
        node = node[part]
    last = parts[-1]
    where = ".".join(str(p) for p in parts[:-1]) or "the scenario"
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ConfigError(f"{key!r}: {where} has no element {last}")
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ConfigError(f"{key!r}: {where} is a value, not a table")


# -- reading a spec -----------------------------------------------------------------------
def _resolve_base(spec_path: pathlib.Path, base) -> pathlib.Path:
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{spec_path}: base: expected a scenario file or a shipped "
                          f"scenario's name, got {base!r}")
    cand = pathlib.Path(base)
    if not cand.is_absolute():
        cand = spec_path.parent / cand
    if cand.is_file():
        return cand
    shipped = shipped_scenarios()
    if base in shipped:
        return shipped[base][0]
    raise ConfigError(f"{spec_path}: base: {base!r} is neither a file (relative to the spec) "
                      f"nor a shipped scenario; shipped: {', '.join(shipped)}")


def _read_toml(path: pathlib.Path, what: str) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def _check_key(spec_path, table: str, key: str) -> None:
    _split(key)
    if key in ("controller.law", "law"):
        raise ConfigError(f"{spec_path}: [{table}] {key!r}: the law is chosen by laws = [...]")


def _flatten(key: str, value) -> dict:
    """A varying key's value as results.csv columns: a vector spreads over key.0, key.1..."""
    if isinstance(value, list):
        return {f"{key}.{i}": v for i, v in enumerate(value)}
    return {key: value}


def _draw(rng: np.random.Generator, spec_path, key: str, bounds) -> object:
    where = f"{spec_path}: [random] {key!r}"
    if not isinstance(bounds, dict) or set(bounds) != {"low", "high"}:
        raise ConfigError(f"{where}: expected {{low = ..., high = ...}}, got {bounds!r}")
    lo, hi = bounds["low"], bounds["high"]
    if isinstance(lo, list) or isinstance(hi, list):
        if not (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi)):
            raise ConfigError(f"{where}: low and high must be numbers or lists of one length, "
                              f"got {lo!r} and {hi!r}")
        return [_draw(rng, spec_path, f"{key}[{i}]", {"low": a, "high": b})
                for i, (a, b) in enumerate(zip(lo, hi, strict=True))]
    lo, hi = number(f"{where}.low", lo), number(f"{where}.high", hi)
    if hi < lo:
        raise ConfigError(f"{where}: high ({hi}) must be >= low ({lo})")
    return float(rng.uniform(lo, hi))


def case_id(doc: dict, vision: str) -> str:
    """A case's stable id: the first 12 hex digits of the SHA-1 of its scenario document
    (keys sorted) and vision mode; the same spec gives the same ids on any machine."""
    text = json.dumps({"scenario": doc, "vision": vision}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _blame(spec_path, base, fixed_doc: dict, varying: dict, tables: dict,
           checks: StartChecks, index: int, message: str) -> str:
    """The error of a case that fails its checks, naming what causes it: [set] (with the
    base), one varying key's value (it fails alone, with the same message), or else the
    case's combination of values."""
    if checks.fails_alike(fixed_doc, message):
        return f"{spec_path}: [set] (on the base {base.name}): {message}"
    for key, value in varying.items():
        if checks.fails_alike(_case_doc(spec_path, fixed_doc, {key: value}, tables), message):
            return f"{spec_path}: [{tables[key]}] {key!r} = {value!r}: {message}"
    return f"{spec_path}: case {index} ({json.dumps(varying)}): {message}"


def _applied(doc: dict, values: dict, where) -> dict:
    """A copy of `doc` with each key of `values` set; an error names the spec's table
    (`where(key)`: "path: [table]")."""
    doc = copy.deepcopy(doc)
    for key, value in values.items():
        try:
            apply_key(doc, key, value)
        except ConfigError as exc:
            raise ConfigError(f"{where(key)} {exc}") from None
    return doc


def _case_doc(spec_path, fixed_doc: dict, varying: dict, tables: dict) -> dict:
    """The base with [set] and one case's grid and random values."""
    return _applied(fixed_doc, varying, lambda key: f"{spec_path}: [{tables[key]}]")


def shipped_sweeps() -> dict[str, pathlib.Path]:
    """The sweep specs shipped with the package: name -> file."""
    return {f.stem: f for f in sorted(SWEEPS_DIR.glob("*.toml"))}


def resolve_spec(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """A spec file, or a shipped spec's name (`slopes`, `gains`, `friction`)."""
    path = pathlib.Path(name_or_path)
    if path.is_file():
        return path
    shipped = shipped_sweeps()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise ConfigError(f"sweep spec {str(name_or_path)!r} is neither a file nor a shipped "
                      f"sweep; shipped: {', '.join(shipped)}")


def load_spec(name_or_path: str | pathlib.Path) -> SweepSpec:
    """Read a sweep spec (a file or a shipped name) and validate every case (see the
    module docstring)."""
    path = resolve_spec(name_or_path)
    return spec_from_raw(_read_toml(path, "sweep spec"), path)


def spec_from_raw(raw: dict, path: pathlib.Path) -> SweepSpec:
    """A spec from its parsed TOML `raw`, read from `path` (a base relative to the spec is
    found from it): what `load_spec` does once the file is read, for a spec adapted in
    code (`case1_map` drops a reading the controller does not know yet)."""
    raw = copy.deepcopy(raw)
    for key in raw:
        if key not in SPEC_KEYS:
            raise ConfigError(f"{path}: unknown key {key!r}; valid keys: {', '.join(SPEC_KEYS)}")
    base = _resolve_base(path, raw.get("base"))
    base_doc = _read_toml(base, "scenario")

    laws = raw.get("laws", ["hvfc"])
    if not isinstance(laws, list) or not laws:
        raise ConfigError(f"{path}: laws: expected a non-empty list of laws (built-in: "
                          f"{BUILTIN}, or 'package.module:Class'), got {laws!r}")
    for law in laws:
        try:
            resolve_law(law)  # a user's law too (control/laws.py)
        except LawError as exc:
            raise ConfigError(f"{path}: laws: {exc}") from None
    if len(set(laws)) != len(laws):
        raise ConfigError(f"{path}: laws: {laws!r} names a law twice")
    vision = raw.get("vision", "project")
    if vision not in VISION_MODES:
        raise ConfigError(f"{path}: vision: expected one of {VISION_MODES}, got {vision!r}")

    tables = {}
    for name in ("set", "grid", "random"):
        t = raw.get(name, {})
        if not isinstance(t, dict):
            raise ConfigError(f"{path}: [{name}]: expected a table, got {t!r}")
        tables[name] = dict(t)
    fixed = dict(tables["set"])
    if "duration" in raw:
        if "duration" in fixed:
            raise ConfigError(f"{path}: duration is given twice (top level and [set])")
        fixed = {"duration": number(f"{path}: duration", raw["duration"], 0.0, lo_open=True),
                 **fixed}
    grid = tables["grid"]
    rand = tables["random"]
    n_draws = seed = None
    if rand:
        if "n" not in rand:
            raise ConfigError(f"{path}: [random]: n (the number of draws) is missing")
        n_draws = number(f"{path}: [random] n", rand.pop("n"), 1, 100000, integer=True)
        seed = number(f"{path}: [random] seed", rand.pop("seed", 0), 0, 2**63, integer=True)
        if not rand:
            raise ConfigError(f"{path}: [random]: n is given but no key to draw")
    seen: dict[str, str] = {}
    for name, table in (("set", fixed), ("grid", grid), ("random", rand)):
        for key in table:
            _check_key(path, name, key)
            if key in seen:
                raise ConfigError(f"{path}: {key!r} is in both [{seen[key]}] and [{name}]")
            seen[key] = name
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{path}: [grid] {key!r}: expected a non-empty list of values, "
                              f"got {values!r}")
        kinds = {isinstance(v, list) for v in values}
        if len(kinds) > 1:
            raise ConfigError(f"{path}: [grid] {key!r}: mixes numbers and lists: {values!r}")

    fixed_doc = _applied(base_doc, fixed, lambda key: f"{path}: [set]")
    rng = np.random.default_rng(seed)
    draws = [{key: _draw(rng, path, key, b) for key, b in rand.items()}
             for _ in range(n_draws or 0)] or [{}]
    points = [dict(zip(grid, combo, strict=True))
              for combo in itertools.product(*grid.values())] if grid else [{}]

    checks = StartChecks()
    cases, columns = [], None
    for point in points:
        for draw in draws:
            varying = {**point, **draw}
            i = len(cases)
            doc = _case_doc(path, fixed_doc, varying, seen)
            try:
                scenario = checks.scenario(doc)
            except ConfigError as exc:
                raise ConfigError(_blame(path, base, fixed_doc, varying, seen, checks, i,
                                         str(exc))) from None
            refused = checks.refusal(scenario)
            params = {}
            for key, value in varying.items():
                params.update(_flatten(key, value))
            if columns is None:
                columns = tuple(params)
            elif tuple(params) != columns:
                raise ConfigError(f"{path}: case {i} ({json.dumps(varying)}): its vectors "
                                  f"differ in length from case 0's")
            cases.append(Case(index=i, case_id=case_id(doc, vision), params=params, doc=doc,
                              refused=refused))
    if all(c.refused for c in cases):
        c = cases[0]
        raise ConfigError(f"{path}: the rig refuses every case at its start, e.g. case 0 "
                          f"({json.dumps(c.params)}): {c.refused}")
    ids = [c.case_id for c in cases]
    if len(set(ids)) != len(ids):
        dup = next(c for c in cases if ids.count(c.case_id) > 1)
        raise ConfigError(f"{path}: case {dup.index} ({json.dumps(dup.params)}) occurs twice: "
                          f"a grid list repeats a value")
    for c in cases:  # numbers only, so results.csv reads back the same
        for k, v in c.params.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{path}: case {c.index}: {k} = {v!r} is not finite")
    return SweepSpec(path=path, base=base, laws=tuple(laws), vision=vision, fixed=fixed,
                     grid_keys=tuple(grid), random_keys=tuple(rand),
                     param_columns=columns or (), cases=tuple(cases))


def succeeded(metrics: dict) -> bool:
    """Success: final pixel error < 1 px and final force error < 0.3 N, not diverged, and no
    safety stop. (`safety_stops` is read here only; runs from before the metric had none.)"""
    safety_stops = metrics.get("safety_stops", 0)
    return bool(metrics["pixel_error_final_px"] < SUCCESS_PIXEL_PX
                and metrics["force_error_final_N"] < SUCCESS_FORCE_N
                and not metrics["diverged"] and int(safety_stops) == 0)
