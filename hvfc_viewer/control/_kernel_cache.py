"""numba's on-disk cache for this wing's kernels, keyed on all of their sources at once.

numba keys a cached kernel on its own source file only. The loop's step
(`step.controller_step`) calls kernels of `kernels.py` and `safety.py` and bakes in the
constants of `layout.py` and the records of `records.py` (the camera's with it, from
rig/camera.py); with numba's key, editing one of those would leave the step's cached
machine code stale. The locators below (numba's own, one method changed) stamp every
kernel of these modules with a digest of all of them: any change recompiles them all.
Kernels elsewhere are cached as numba does by default.
"""

from __future__ import annotations

import hashlib
import pathlib

from numba.core import caching

HERE = pathlib.Path(__file__).resolve().parent
KERNEL_SOURCES = ("layout.py", "records.py", "kernels.py", "safety.py", "extended.py",
                  "step.py")


def sources_digest(paths) -> bytes:
    """SHA-256 over the files' names and bytes, in order."""
    h = hashlib.sha256()
    for p in paths:
        p = pathlib.Path(p)
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.digest()


# the sources the kernels depend on beyond their own: the camera's record (records.CAMERA)
RECORD_SOURCES = (HERE.parent / "rig" / "camera.py",)
DIGEST = sources_digest([*(HERE / name for name in KERNEL_SOURCES), *RECORD_SOURCES])


def _wing_locator(base: type) -> type:
    class WingLocator(base):
        @classmethod
        def from_function(cls, py_func, py_file):
            p = pathlib.Path(py_file).resolve()
            if p.parent != HERE or p.name not in KERNEL_SOURCES:
                return None
            return super().from_function(py_func, py_file)

        def get_source_stamp(self):
            return DIGEST

    WingLocator.__name__ = WingLocator.__qualname__ = f"Wing{base.__name__}"
    return WingLocator


def install() -> None:
    """Put the wing's locators first in numba's list (once)."""
    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    classes = impl._locator_classes
    if any(getattr(c, "__name__", "").startswith("Wing") for c in classes):
        return
    bases = [getattr(caching, n) for n in ("UserProvidedCacheLocator", "InTreeCacheLocator",
                                            "UserWideCacheLocator")]
    classes[:0] = [_wing_locator(b) for b in bases]


install()
