"""mnslice: STL to 4-axis G-code for concurrent multi-nozzle printing on a rotary platform.

Import layout: ``mnslice.slicer`` (folder ``slicer/``), ``mnslice.planner`` (``planner/``),
``mnslice.gcode`` (``gcode/``); ``mnslice.config``, ``mnslice.frames`` and ``mnslice.cli``
live in ``src/mnslice/``.
"""

__version__ = "0.1.0"
