"""The simulator's former places in :mod:`geomap.bev`, kept working with a DeprecationWarning.

The synthetic world (camera views, LiDAR, relief, placement, appearance) is :mod:`geomap.sim`.
``geomap.bev.render_views`` and the other names that lived here resolve to the same objects in
:mod:`geomap.sim` (:func:`moved_attribute`, the package's ``__getattr__``), and the old
submodules ``geomap.bev.lidar_sim``, ``.views``, ``.world``, ``.scene`` and ``.relief`` import
as aliases of their new modules (:class:`MovedFinder`, a meta-path finder). Nothing of
:mod:`geomap.sim` is imported before such a name is asked for, so :mod:`geomap.bev` stays a
leaf.

>>> import warnings
>>> with warnings.catch_warnings(record=True) as w:
...     warnings.simplefilter("always")
...     import geomap.bev.lidar_sim as old
...     import geomap.sim.lidar as new
>>> old.simulate_sweep is new.simulate_sweep, w[0].category.__name__
(True, 'DeprecationWarning')
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__all__ = ["MOVED_NAMES", "MOVED_MODULES", "moved_attribute", "MovedFinder", "install"]

#: ``geomap.bev`` attribute -> the :mod:`geomap.sim` module that holds it now.
MOVED_NAMES = {
    "paint_bev": "geomap.sim.paint", "render_views": "geomap.sim.camera", "place_occluders": "geomap.sim.placement",
    "GroundRelief": "geomap.sim.relief", "relief_hits": "geomap.sim.relief",
    "render_relief_ground": "geomap.sim.relief", "Appearance": "geomap.sim.appearance",
    "scene_poles": "geomap.sim.placement", "LidarConfig": "geomap.sim.lidar",
    "build_lidar_scene": "geomap.sim.lidar", "simulate_sweep": "geomap.sim.lidar",
}
#: former ``geomap.bev`` submodule -> the :mod:`geomap.sim` modules its names are in now.
MOVED_MODULES = {
    "lidar_sim": ("geomap.sim.lidar",),
    "relief": ("geomap.sim.relief",),
    "scene": ("geomap.sim.appearance", "geomap.sim.placement"),
    "views": ("geomap.sim.camera", "geomap.sim.paint", "geomap.sim.placement"),
    "world": ("geomap.sim.light", "geomap.sim.paint"),
}


def _warn(old: str, new: str, stacklevel: int) -> None:
    """The DeprecationWarning, attributed to the user's line ``stacklevel`` frames up (import
    machinery frames are skipped by :mod:`warnings`)."""
    warnings.warn(f"{old} moved to {new}; import it from there (the old name will be removed)",
                  DeprecationWarning, stacklevel=stacklevel + 1)


def moved_attribute(name: str):
    """The object a former ``geomap.bev`` attribute ``name`` names now (with a DeprecationWarning).

    Raises:
        AttributeError: ``name`` is not a moved name.
    """
    if name in MOVED_MODULES:  # ``from geomap.bev import lidar_sim``: warn here, at the user's line
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            module = importlib.import_module(f"geomap.bev.{name}")
        _warn(module.__name__, " / ".join(MOVED_MODULES[name]), 3)
        return module
    module = MOVED_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'geomap.bev' has no attribute {name!r}")
    _warn(f"geomap.bev.{name}", f"geomap.sim.{name}", 3)  # this, geomap.bev.__getattr__, the user
    return getattr(importlib.import_module(module), name)


class MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``geomap.bev.<old>`` as a module whose attributes are those of its new modules."""

    def find_spec(self, fullname, path=None, target=None):
        prefix, _, name = fullname.rpartition(".")
        if prefix == "geomap.bev" and name in MOVED_MODULES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        return None  # the default module object

    def exec_module(self, module):
        targets = [importlib.import_module(t) for t in MOVED_MODULES[module.__name__.rpartition(".")[2]]]
        _warn(module.__name__, " / ".join(t.__name__ for t in targets), 2)  # this, (importlib), the user

        def __getattr__(attr):
            for t in targets:
                if hasattr(t, attr):
                    return getattr(t, attr)
            raise AttributeError(f"module {module.__name__!r} has no attribute {attr!r} "
                                 f"(it moved to {' / '.join(t.__name__ for t in targets)})")

        module.__getattr__ = __getattr__
        module.__all__ = [n for t in targets for n in getattr(t, "__all__", ())]
        module.__doc__ = f"Moved to {' / '.join(t.__name__ for t in targets)} (deprecated alias)."


def install() -> None:
    """Put one :class:`MovedFinder` on ``sys.meta_path`` (idempotent)."""
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedFinder())
