"""The scenario loader fuzzed: the shipped default scenario with keys given wrong types,
NaN, infinite, huge, negative or zero values, tables removed or made scalars, unknown keys
and random disturbances, occlusions and surface motions added. Every such document is
either refused with a ConfigError naming a key it touched, or accepted, and then a short
headless run (the rig built from it, 50 ticks, projected vision) stays finite: no other
exception, no NaN metric, no NaN in the log, its time never jumping back.

The quick subset runs 30 examples; the slow one 1000 (~27 % accepted; about 0.03 s each
when accepted, the rig's model built without its visual meshes, ~1 ms when refused:
~10 s in all).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re

import numpy as np
import pytest
import tomllib
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hvfc_viewer.control.safety import MAX_FORCE_BOUND_N
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig.plant import DISTURBANCE_MAX_N, Plant
from hvfc_viewer.sim import scenario as scn
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.runner import compute_metrics
from hvfc_viewer.sim.scenario import resolve_scenario, scenario_from_dict

DEFAULT = tomllib.loads(resolve_scenario("default").read_text())
TICKS = 50
NAN_BY_DESIGN = {"first_contact_t"}  # NaN: no contact yet (the runner's documented value)
LOG_NAN_BY_DESIGN = {"p_meas"}  # NaN: no detection on that tick

_NUMBERS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e9, -1e9, 2**63,
                     -(2**63), 2**64, 0, 0.0, -0.0, -1, -1.0, 1e-300, 5e-324]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
)
_WRONG_TYPES = st.one_of(
    st.text(max_size=6), st.booleans(), st.lists(_NUMBERS, max_size=8),
    st.dictionaries(st.text(max_size=4), _NUMBERS, max_size=3), st.builds(list), st.builds(dict),
    st.just(None), st.lists(st.text(max_size=3), min_size=1, max_size=3))
_VALUES = st.one_of(_NUMBERS, _WRONG_TYPES)


def _leaves(doc, path=()):
    """Paths (tuples of keys and list indices) to every value of `doc`, tables included."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for key, value in items:
        out.append(path + (key,))
        if isinstance(value, (dict, list)):
            out += _leaves(value, path + (key,))
    return out


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _parent(doc, path):
    for key in path[:-1]:
        doc = doc[key]
    return doc


@st.composite
def mutated_documents(draw):
    """(document, the names it touched): 1 to 3 mutations of the default scenario."""
    doc = copy.deepcopy(DEFAULT)
    touched: set[str] = set()
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["set", "set", "element", "delete", "extra",
                                     "table_scalar", "array", "valid_key", *["scale"] * 8]))
        paths = _leaves(doc)
        numeric = [p for p in paths if _is_number(_parent(doc, p)[p[-1]])]
        if kind == "scale" and numeric:  # a plausible value, or just past a range's end
            path = draw(st.sampled_from(numeric))
            parent = _parent(doc, path)
            value = parent[path[-1]] * draw(st.sampled_from([0.5, 0.8, 0.9, 1.1, 1.25, 2.0,
                                                             10.0, -1.0]))
            parent[path[-1]] = (int(value) if isinstance(parent[path[-1]], int)
                                and draw(st.booleans()) else value)
            touched |= {str(k) for k in path}
        elif kind in ("set", "delete") and paths:
            path = draw(st.sampled_from(paths))
            parent = _parent(doc, path)
            if kind == "set":
                parent[path[-1]] = draw(_VALUES)
            elif isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent.pop(path[-1])
            touched |= {str(k) for k in path}
        elif kind == "element":
            lists = [p for p in paths if isinstance(_parent(doc, p)[p[-1]], list)]
            if lists:
                path = draw(st.sampled_from(lists))
                values = _parent(doc, path)[path[-1]]
                if values and draw(st.booleans()):
                    values[draw(st.integers(0, len(values) - 1))] = draw(_NUMBERS)
                else:  # one more, or one fewer
                    (values.append(draw(_NUMBERS)) if draw(st.booleans()) or not values
                     else values.pop())
                touched |= {str(k) for k in path}
        elif kind == "extra":
            table = draw(st.sampled_from([None, *(k for k in doc if isinstance(doc[k], dict))]))
            key = draw(st.sampled_from(["unknown", "f_D", "K_S", "dt", "gravity", ""]))
            (doc if table is None else doc[table])[key] = draw(_VALUES)
            touched |= {key, str(table)}
        elif kind == "table_scalar":
            table = draw(st.sampled_from([*scn._TABLES]))
            doc[table] = draw(_VALUES)
            touched.add(table)
        elif kind == "array":  # a [[disturbance]], [[occlusion]] or [[surface_motion]]
            name = draw(st.sampled_from(scn._ARRAYS))
            keys = draw(st.lists(st.sampled_from(scn._TABLES[name]), unique=True))
            entry = {k: draw(_VALUES | _typical(name, k)) for k in keys}
            doc.setdefault(name, [])
            if isinstance(doc[name], list):
                doc[name].append(entry)
            touched |= {name, *keys}
        else:  # a valid key the default leaves out, with any value
            table = draw(st.sampled_from([t for t in scn._TABLES if t not in scn._ARRAYS]))
            key = draw(st.sampled_from(scn._TABLES[table]))
            if not isinstance(doc.get(table, {}), dict):
                continue
            doc.setdefault(table, {})[key] = draw(_VALUES)
            touched |= {table, key}
    return doc, touched


def _typical(name: str, key: str):
    """Values of the kind an array table's key takes (so that some entries are admitted)."""
    if key in ("force", "velocity"):
        return st.lists(st.floats(-200.0, 200.0), min_size=3, max_size=3)
    if key == "link":
        return st.integers(0, 8)
    if key == "profile":
        return st.sampled_from(["constant", "sine", "square"])
    return st.floats(0.0, 0.1)  # start, stop: within the short run


_SCHEMA = set(scn._TABLES) | set(scn._TOP) | {k for keys in scn._TABLES.values() for k in keys}
_LEADING_KEY = re.compile(r"^\[*(\w+)\]*(?:\[\d+\]|\s#\d+)?(?:\.(\w+))?(?:\[\d+\])?[:, ]")


def _names_a_key(message: str, touched: set[str]) -> bool:
    """The refusal names a key, a table or an index the mutations touched, or starts with
    a key of the scenario (a rule across keys, e.g. a target the moved camera sees off
    the surface: "target.pixel: ...")."""
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*|\d+", message))
    if words & touched or any(f"'{t}'" in message for t in touched):
        return True
    lead = _LEADING_KEY.match(message)
    return lead is not None and {g for g in lead.groups() if g} <= _SCHEMA


def check(doc: dict, touched: set[str]) -> str:
    """Refused naming a touched key, or accepted and run finite; returns which."""
    try:
        sc = scenario_from_dict(doc)
        sc = dataclasses.replace(sc, duration=TICKS * 1e-3)  # (a long duration: a big log)
        plant = Plant(sc.scene, visuals=False)
    except ConfigError as exc:
        assert _names_a_key(str(exc), touched), (str(exc), touched)
        return "refused"
    try:
        try:
            loop = Loop.from_scenario(sc, vision="project", plant=plant)
        except ConfigError as exc:  # the targets' admission, with the rig built
            assert _names_a_key(str(exc), touched), (str(exc), touched)
            return "refused"
        # what is admitted keeps within the named limits
        assert loop.force_bound <= MAX_FORCE_BOUND_N
        direction = sc.force.direction
        assert direction is None or math.hypot(*direction) == pytest.approx(1.0)
        assert all(math.hypot(*d.force) <= DISTURBANCE_MAX_N for d in sc.disturbances)
        for _ in range(TICKS):
            loop.tick()
        t = loop.log.arrays()["t"]
        np.testing.assert_allclose(np.diff(t), loop.dt, rtol=1e-9)  # never reset, nor frozen
        metrics = compute_metrics(loop, 1.0)
        for key, value in metrics.items():
            if isinstance(value, float) and key not in NAN_BY_DESIGN:
                assert math.isfinite(value), (key, value, touched)
        for name, column in loop.log.arrays().items():
            if name not in LOG_NAN_BY_DESIGN:
                assert np.all(np.isfinite(column)), (name, touched)
        assert loop.plant.unstable is None, loop.plant.unstable
        return "ran"
    finally:
        plant.close()


def test_the_default_document_is_admitted_and_runs():
    assert check(copy.deepcopy(DEFAULT), set()) == "ran"


FUZZ = dict(deadline=None, database=None, derandomize=False,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _with(table: str, **keys) -> tuple[dict, set[str]]:
    doc = copy.deepcopy(DEFAULT)
    if table in scn._ARRAYS:
        doc[table] = [keys]
    else:
        doc[table].update(keys)
    return doc, {table, *keys}


@settings(max_examples=30, **FUZZ)
@given(mutated_documents())
@example(_with("force", f_d=1e308))  # the defects found before (each passed validation)
@example(_with("force", f_d=200.0))
@example(_with("safety", max_force_N=1e308))
@example(_with("force", direction=[1e200, 1e200, 0.0]))  # was normalised to zero
@example(_with("disturbance", force=[0.0, 1e9, 0.0], start=0.01, stop=0.04))
@example(_with("metrics", start=-1.0))
def test_a_mutated_scenario_is_refused_by_name_or_runs_finite(case):
    check(*case)


@pytest.mark.slow
@settings(max_examples=1000, **FUZZ)
@given(mutated_documents())
def test_a_thousand_mutated_scenarios_are_refused_by_name_or_run_finite(case):
    check(*case)
