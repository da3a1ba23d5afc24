"""Our trapezoidal estimate against PrusaSlicer 2.5's own (GCodeProcessor, normal mode)."""

import re
import shutil
import subprocess

import pytest

from mnslice.gcode.reader import read_program
from mnslice.analysis.timing import estimate

from _paths import SHARED_MODELS as MODELS

PRUSA = shutil.which("prusa-slicer")
CASES = [("20mm-xyz-cube.stl", 1.0), ("bolt_25x8_socket.stl", 1.0), ("torus.STL", 25.4)]


def _seconds(text: str) -> float:
    m = re.search(r"; estimated printing time \(normal mode\) = (.*)", text)
    assert m, "no estimate in PrusaSlicer output"
    s = 0.0
    for val, unit in re.findall(r"(\d+)([dhms])", m.group(1)):
        s += int(val) * {"d": 86400, "h": 3600, "m": 60, "s": 1}[unit]
    return s


@pytest.mark.skipif(PRUSA is None, reason="prusa-slicer not installed")
@pytest.mark.skipif(not MODELS.is_dir(), reason=f"shared models folder {MODELS} absent")
@pytest.mark.parametrize("flavor", ["marlin2", "reprapfirmware"])
@pytest.mark.parametrize("model,scale", CASES)
def test_estimate_within_3_percent(tmp_path, model, scale, flavor):
    src = MODELS / model
    if not src.is_file():
        pytest.skip(f"{src} absent")
    out = tmp_path / "out.gcode"
    cmd = [PRUSA, "--export-gcode", "--gcode-flavor", flavor,
           "--machine-limits-usage", "emit_to_gcode", "--scale", str(scale),
           "-o", str(out), str(src)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if res.returncode != 0 or not out.is_file():
        pytest.skip(f"prusa-slicer failed: {res.stderr[-300:]}")
    ref = _seconds(out.read_text())
    ours = estimate(read_program(out)).total
    assert ref > 60
    assert abs(ours - ref) / ref < 0.03, (ours, ref)
