"""Extrusion roles: one enum with the ``;TYPE:`` names and the viewer colours.

The planner tags passes with a :class:`Feature`, the toolpath stores its value per move and
nozzle, the writer writes its name after ``;TYPE:``, the reader maps names back to the same
values (``Moves.feature``) and the viewer colours them. The names are PrusaSlicer's
(``ExtrusionRole.hpp``, and the contract's list, ``../shared/spec/gcode-contract.md``), so
PrusaSlicer's G-code viewer colours a one-nozzle program the same way; the colours are its
viewer's.

The values are stable indices: the six roles mnslice has always planned come first, then the
other names readers meet (PrusaSlicer's and Cura's, plus ``Travel`` and ``Other``), then
``Thin wall``. ``NO_FEATURE`` (-1) marks moves outside any run (a layer's first moves).
"""

from __future__ import annotations

from enum import IntEnum


class Feature(IntEnum):
    EXTERNAL_PERIMETER = 0
    PERIMETER = 1
    INTERNAL_INFILL = 2
    SOLID_INFILL = 3
    TOP_SOLID_INFILL = 4
    SKIRT_BRIM = 5
    OVERHANG_PERIMETER = 6
    BRIDGE_INFILL = 7
    GAP_FILL = 8
    SUPPORT_MATERIAL = 9
    SUPPORT_MATERIAL_INTERFACE = 10
    WIPE_TOWER = 11
    IRONING = 12
    CUSTOM = 13
    TRAVEL = 14
    OTHER = 15
    THIN_WALL = 16

    @property
    def label(self) -> str:
        """The ``;TYPE:`` name."""
        return FEATURE_NAMES[self]

    @property
    def color(self) -> str:
        return FEATURE_COLORS[self]

    @classmethod
    def from_label(cls, name: str) -> Feature:
        """The role a ``;TYPE:`` name stands for (``OTHER`` for a name it does not know)."""
        return cls(_BY_NAME.get(name, cls.OTHER))


NO_FEATURE = -1

#: ``;TYPE:`` name of each :class:`Feature`, by value.
FEATURE_NAMES = (
    "External perimeter", "Perimeter", "Internal infill", "Solid infill", "Top solid infill",
    "Skirt/Brim", "Overhang perimeter", "Bridge infill", "Gap fill", "Support material",
    "Support material interface", "Wipe tower", "Ironing", "Custom", "Travel", "Other",
    "Thin wall",
)
#: The roles mnslice's planner lays today (the part study's time-by-feature columns).
PLANNED_FEATURES = FEATURE_NAMES[:6]

UNKNOWN_COLOR = "#808080"
THIN_WALL_COLOR = "#c8a060"   # PrusaSlicer has no such role: a tan between its perimeters' colours
#: PrusaSlicer's G-code viewer colours, by value (grey where it has none).
FEATURE_COLORS = (
    "#ff7d38", "#ffe64d", "#b03029", "#9654cc", "#f04040", "#00876e", "#0000ff", "#4d80ba",
    "#aaaaaa", "#00c000", "#008000", "#b3e3ab", "#ff8c69", "#5ed194", UNKNOWN_COLOR,
    UNKNOWN_COLOR, THIN_WALL_COLOR,
)
INFILL_FEATURES = (Feature.INTERNAL_INFILL, Feature.SOLID_INFILL, Feature.TOP_SOLID_INFILL)
PERIMETER_FEATURES = (Feature.EXTERNAL_PERIMETER, Feature.PERIMETER)
#: their ``;TYPE:`` names (readers of programs work by name)
INFILL_NAMES = tuple(f.label for f in INFILL_FEATURES)
PERIMETER_NAMES = tuple(f.label for f in PERIMETER_FEATURES)

_BY_NAME = {name: i for i, name in enumerate(FEATURE_NAMES)}


def feature_color(name: str) -> str:
    """Viewer colour of a ``;TYPE:`` name (grey for a name it does not know)."""
    i = _BY_NAME.get(name)
    return UNKNOWN_COLOR if i is None else FEATURE_COLORS[i]
