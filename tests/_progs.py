"""Small hand-written programs shared by the reader / simulate / timing tests."""

from pathlib import Path

DATA = Path(__file__).parent / "data"


def header(n=2, offsets="0,0 20,0"):
    return "\n".join([
        "; mnslice:contract = 1",
        f"; mnslice:nozzles = {n}",
        f"; mnslice:offsets = {offsets}",
        "; mnslice:nozzle_diameters = " + " ".join(["0.4"] * n),
        "; mnslice:filament_diameter = 1.75",
        "; mnslice:line_width = 0.45",
        "; mnslice:layer_height = 0.2",
        "; mnslice:first_layer_height = 0.2",
        "; mnslice:platform_radius = 100",
        "; mnslice:travel_limits = -150,150 -150,150",
        "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0",
        "; mnslice:source = test.stl",
        "G90", "M83", ""])
