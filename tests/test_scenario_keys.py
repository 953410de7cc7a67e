"""docs/scenarios.md's key tables are the generator's output (sim/scenario_keys.py), read
off the validator: the committed page cannot drift from what the loader admits."""

import re

from hvfc_viewer.sim import scenario as sc_mod
from hvfc_viewer.sim import scenario_keys as keys


def test_the_committed_page_equals_the_generators_output():
    page = keys.DOC_PAGE.read_text()
    assert keys.page_with_keys(page, keys.markdown()) == page, (
        "docs/scenarios.md is stale: run .venv/bin/python -m hvfc_viewer.sim.scenario_keys "
        "--write")


def test_every_key_the_loader_accepts_has_a_row():
    tables = keys.markdown()
    rows = re.findall(r"^\| `(\w+)` \|", tables, flags=re.M)
    expected = [*sc_mod._TOP, *(k for ks in sc_mod._TABLES.values() for k in ks)]
    assert rows == expected


def test_ranges_and_defaults_are_the_validators():
    assert keys.range_of(None, "duration") == "(0, 3600]"
    assert keys.range_of("force", "f_d") == "[0.5, 30]"
    assert keys.range_of("camera", "width") == "integer [16, 4096]"
    assert keys.range_of("surface", "size") == "2 numbers, each in (0, 5]"
    assert keys.range_of("sensors", "tau_e") == "expected one of ('exact', 'observer')"
    assert keys.range_of("safety", "trip_ms") == "(1, 10000]"
    defaults = keys._parse({})
    assert keys.default_of("force", "direction", defaults, keys.comments()) == '`"measured"`'
    assert keys.default_of("controller", "K_hold", defaults) == "300"
    assert keys.default_of("occlusion", "stop", defaults) == "required"
    assert keys.comments()[("surface", "stiffness")][:2] == ("N/m", "")
