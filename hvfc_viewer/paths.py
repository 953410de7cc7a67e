"""Where the project's files and the Panda description live on disk."""

from __future__ import annotations

import importlib.metadata
import os
import pathlib
import site
import sys

PACKAGE_DIR = pathlib.Path(__file__).resolve().parent


def _assets_dir() -> pathlib.Path:
    """The scene and the scenario files: inside the package when installed from a wheel
    (`hvfc_viewer/assets`, where the build puts them), else the checkout's `assets/`."""
    for cand in (PACKAGE_DIR / "assets", PACKAGE_DIR.parent / "assets"):
        if (cand / "scene.xml").is_file():
            return cand
    raise FileNotFoundError(f"hvfc_viewer's assets are missing: neither {PACKAGE_DIR / 'assets'} "
                            f"nor {PACKAGE_DIR.parent / 'assets'} holds scene.xml")


ASSETS_DIR = _assets_dir()
SCENARIOS_DIR = ASSETS_DIR / "scenarios"
ROBOT_PACKAGE = "example-robot-data"
_RELATIVE_DIR = pathlib.Path("share", "example-robot-data", "robots", "panda_description")


def panda_description_dir() -> pathlib.Path:
    """The ``robots/panda_description`` folder of example-robot-data (URDF and meshes).

    Looks in ``<site-packages>/cmeel.prefix/share/...`` (the PyPI wheel, which has no Python
    module to import: where its metadata is, then the interpreter's site folders) and in
    ``<prefix>/share/...`` (conda / robotpkg installs). Raises FileNotFoundError listing
    every folder searched.
    """
    try:
        site_dirs = [str(importlib.metadata.distribution(ROBOT_PACKAGE).locate_file(""))]
    except importlib.metadata.PackageNotFoundError:
        site_dirs = []
    site_dirs += site.getsitepackages()
    if site.ENABLE_USER_SITE:
        site_dirs.append(site.getusersitepackages())
    roots = [pathlib.Path(sp, "cmeel.prefix") for sp in site_dirs]
    roots += [pathlib.Path(sys.prefix), pathlib.Path(sys.base_prefix)]
    candidates = list(dict.fromkeys(root / _RELATIVE_DIR for root in roots))
    for cand in candidates:
        if (cand / "urdf" / "panda.urdf").is_file():
            return cand
    searched = "\n  ".join(str(c) for c in candidates)
    raise FileNotFoundError(
        f"the Panda description was not found (is the PyPI package '{ROBOT_PACKAGE}' "
        f"installed?). Searched:\n  {searched}"
    )


def panda_urdf() -> pathlib.Path:
    return panda_description_dir() / "urdf" / "panda.urdf"


def cache_dir() -> pathlib.Path:
    """Folder for derived files (converted meshes); $HVFC_CACHE_DIR overrides."""
    env = os.environ.get("HVFC_CACHE_DIR")
    return pathlib.Path(env) if env else pathlib.Path.home() / ".cache" / "hvfc_viewer"
