"""The laws the rig runs, by name: the built-in ones, compiled, and a user's (`api.Law`).

The built-in laws run in one compiled call per tick (`step.controller_step`): the paper's
HVFC, its PVFC baseline, and the extended law (extended.py). Any other name is a user's
law: "package.module:Class", "path/to/file.py:Class", or a name registered by an installed
package under the entry point group `hvfc_viewer.laws`.
"""

from __future__ import annotations

from .api import Law, LawError, entry_point_laws, load_law_class
from .layout import LAW_EXTENDED, LAW_HVFC, LAW_NAMES, LAW_PVFC

# the built-in laws by name -> their id in the compiled step
BUILTIN_LAWS = dict(zip(LAW_NAMES, (LAW_HVFC, LAW_PVFC, LAW_EXTENDED), strict=True))


def available_laws() -> tuple[str, ...]:
    """The laws to choose from by name (the page's dropdown): the built-in ones, then the
    installed packages' (entry points)."""
    return (*BUILTIN_LAWS, *sorted(n for n in entry_point_laws() if n not in BUILTIN_LAWS))


def resolve_law(name) -> type[Law] | None:
    """None for a built-in law; a user's law's class; LawError saying why a name is none."""
    if not isinstance(name, str) or not name:
        raise LawError(f"law: expected one of {available_laws()} or 'package.module:Class', "
                       f"got {name!r}")
    if name in BUILTIN_LAWS:
        return None
    registered = entry_point_laws()
    if name in registered:
        return load_law_class(registered[name])
    if ":" not in name:
        raise LawError(f"law: expected one of {available_laws()} or 'package.module:Class', "
                       f"got {name!r}")
    return load_law_class(name)
