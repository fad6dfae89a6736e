"""What the synthetic world shows beyond the painted road and the vehicles, and how it looks.

:class:`Appearance` holds the roadside objects (poles, building facades, vegetation) and the
weather and light (lighting, fog, a wet road, texture variation) of a
:class:`~geomap.sim.Scene`; all of it off by default. Every field has a documented range,
checked when the object is made, so that no setting asks for unbounded work.

>>> Appearance().enabled, Appearance.rich().enabled
(False, True)
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ._common import check_range

__all__ = ["Appearance", "APPEARANCE_RANGES"]

#: ``{field: (lo, hi, zero)}``: the accepted range of each number of an :class:`Appearance`
#: (``zero``: 0 is also accepted, meaning none).
APPEARANCE_RANGES = {
    "poles": (1.0, 500.0, True),
    "vegetation": (0.0, 50.0, False),
    "lighting": (0.0, 2.0, False),
    "fog": (0.0, 1.0, False),
    "wet": (0.0, 1.0, False),
    "texture": (0.0, 2.0, False),
}


@dataclass(frozen=True)
class Appearance:
    """What the synthetic world contains and how it is lit (all off: the plain views).

    Args:
        poles: mean spacing (m) of poles along the boundaries: 0 (none) or in ``[1, 500]``.
        facades: building facades beyond the boundaries (a raised, paved sidewalk 3 to 6 m
            wide between); a bool.
        vegetation: trees and bushes on the sidewalks, about this many per 100 m of boundary,
            in ``[0, 50]`` (0: none).
        lighting: strength of the per-sample light in ``[0, 2]`` (sun direction and brightness
            drawn by seed; 0: the fixed light of the plain views).
        fog: fog density (1 / m) in ``[0, 1]``: a surface at distance ``d`` keeps
            ``exp(-fog d)`` of its contrast against the fog colour (0: no fog).
        wet: wetness of the road in ``[0, 1]``: darker asphalt, sky reflection rising at grazing
            angles and a sun glint.
        texture: strength in ``[0, 2]`` of an extra per-sample tint and large-scale stain of the
            ground texture (0: none).

    Raises:
        ValueError: a number outside its range (the message names the field, the range and
            the value); TypeError: ``facades`` not a bool.

    Example:
        >>> Appearance().enabled, Appearance(fog=0.02).enabled
        (False, True)
        >>> Appearance(wet=2.0)
        Traceback (most recent call last):
        ...
        ValueError: wet: expected a value in [0.0, 1.0], got 2.0
        >>> Appearance(poles=1e-9)
        Traceback (most recent call last):
        ...
        ValueError: poles: expected 0 (none) or a value in [1.0, 500.0], got 1e-09
    """

    poles: float = 0.0
    facades: bool = False
    vegetation: float = 0.0
    lighting: float = 0.0
    fog: float = 0.0
    wet: float = 0.0
    texture: float = 0.0

    def __post_init__(self):
        if not isinstance(self.facades, (bool, np.bool_)):
            raise TypeError(f"facades: expected a bool, got {self.facades!r}")
        for name, (lo, hi, zero) in APPEARANCE_RANGES.items():
            check_range(name, getattr(self, name), lo, hi, zero=zero)

    @property
    def enabled(self) -> bool:
        """Whether anything differs from the plain views."""
        return any(bool(getattr(self, f.name)) for f in fields(self))

    @classmethod
    def rich(cls) -> "Appearance":
        """Everything on at moderate strength (the documented example world).

        Example:
            >>> Appearance.rich().facades
            True
        """
        return cls(poles=20.0, facades=True, vegetation=6.0, lighting=1.0, fog=0.004, wet=0.0, texture=0.5)
