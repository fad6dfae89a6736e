"""Package attributes imported on first use, so that ``import geomap`` and the command line
start without torch (PEP 562 module ``__getattr__``).

>>> import geomap.render
>>> "soft_polyline" in dir(geomap.render), geomap.render.Canvas().size
(True, (256, 128))
"""
from __future__ import annotations

import importlib

__all__ = ["lazy_exports"]


def lazy_exports(package: str, modules: dict[str, tuple[str, ...]]):
    """``(__getattr__, __dir__)`` for a package whose public names live in submodules.

    Args:
        package: the package's ``__name__`` (relative module names are resolved against it).
        modules: ``{module: names}``, e.g. ``{".canvas": ("Canvas", "AP_RASTER_CANVAS")}``.

    Returns:
        The two functions to assign to the package's ``__getattr__`` and ``__dir__``: the first
        imports the name's module (or the submodule of that name) on first access and caches
        the value in the package.
    """
    import sys

    exports = {name: module for module, names in modules.items() for name in names}

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:  # a submodule (``geomap.render.soft``) is imported on first use too
            try:
                return importlib.import_module(f"{package}.{name}")
            except ModuleNotFoundError as e:
                if e.name != f"{package}.{name}":
                    raise
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(importlib.import_module(module, package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
