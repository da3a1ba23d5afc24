"""Our trapezoidal estimate against PrusaSlicer's own (GCodeProcessor, normal mode): within 2 %
(issue 13) on the xyz cube, the bolt and the torus, in several flavours, with the machine limits
in the program (`emit_to_gcode`) or only in its config block (`time_estimate_only`, PrusaSlicer's
default), and with arc fitting where the installed PrusaSlicer has it (2.6 and later)."""

import re
import shutil
import subprocess

import pytest

from mnslice.gcode.reader import read_program
from mnslice.analysis.timing import estimate

from _paths import SHARED_MODELS as MODELS

PRUSA = shutil.which("prusa-slicer")
CASES = [("20mm-xyz-cube.stl", 1.0, "marlin2", "time_estimate_only"),
         ("20mm-xyz-cube.stl", 1.0, "reprapfirmware", "emit_to_gcode"),
         ("20mm-xyz-cube.stl", 1.0, "marlin", "emit_to_gcode"),
         ("20mm-xyz-cube.stl", 1.0, "reprap", "time_estimate_only"),
         ("bolt_25x8_socket.stl", 1.0, "marlin2", "time_estimate_only"),
         ("bolt_25x8_socket.stl", 1.0, "reprapfirmware", "emit_to_gcode"),
         ("torus.STL", 25.4, "marlin2", "time_estimate_only")]

def _has_arc_fitting() -> bool:
    if PRUSA is None:
        return False
    res = subprocess.run([PRUSA, "--help-fff"], capture_output=True, text=True, timeout=60)
    return "--arc-fitting" in res.stdout


def _seconds(text: str) -> float:
    m = re.search(r"; estimated printing time \(normal mode\) = (.*)", text)
    assert m, "no estimate in PrusaSlicer output"
    s = 0.0
    for val, unit in re.findall(r"(\d+)([dhms])", m.group(1)):
        s += int(val) * {"d": 86400, "h": 3600, "m": 60, "s": 1}[unit]
    return s


def _check(tmp_path, model, scale, *options):
    src = MODELS / model
    if not src.is_file():
        pytest.skip(f"{src} absent")
    out = tmp_path / "out.gcode"
    cmd = [PRUSA, "--export-gcode", *options, "--scale", str(scale), "-o", str(out), str(src)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if res.returncode != 0 or not out.is_file():
        pytest.skip(f"prusa-slicer failed: {res.stderr[-300:]}")
    ref = _seconds(out.read_text())
    ours = estimate(read_program(out)).total
    assert ref > 60
    assert abs(ours - ref) / ref < 0.02, (ours, ref)


@pytest.mark.skipif(PRUSA is None, reason="prusa-slicer not installed")
@pytest.mark.skipif(not MODELS.is_dir(), reason=f"shared models folder {MODELS} absent")
@pytest.mark.parametrize("model,scale,flavor,limits", CASES)
def test_estimate_within_2_percent(tmp_path, model, scale, flavor, limits):
    _check(tmp_path, model, scale, "--gcode-flavor", flavor, "--machine-limits-usage", limits)


@pytest.mark.skipif(PRUSA is None, reason="prusa-slicer not installed")
@pytest.mark.skipif(not MODELS.is_dir(), reason=f"shared models folder {MODELS} absent")
@pytest.mark.parametrize("model,scale", [("20mm-xyz-cube.stl", 1.0), ("bolt_25x8_socket.stl", 1.0)])
def test_estimate_within_2_percent_with_arcs(tmp_path, model, scale):
    if not _has_arc_fitting():
        pytest.skip("this prusa-slicer has no --arc-fitting (2.6 and later have it)")
    _check(tmp_path, model, scale, "--arc-fitting", "emit_center")
