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


def plan_program(cfg, plan, name: str):
    """A one-layer ``plan`` (``LayerPlan``) emitted, written as a program (identity transform,
    source ``NAME.stl``) and read back: its ``Program``."""
    import numpy as np

    from mnslice.gcode.reader import read_program
    from mnslice.gcode.writer import ProgramInfo, layers_text, program_text
    from mnslice.planner.crosslayer import unwind
    from mnslice.planner.emit import emit_layer

    toolpath = emit_layer(plan, cfg)
    text = program_text(cfg, ProgramInfo(f"{name}.stl", np.eye(3, 4), {}),
                        [layers_text(unwind([toolpath], 0.0))], plan.layer.z)
    return read_program(name, text=text)
