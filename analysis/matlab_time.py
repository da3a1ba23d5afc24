"""The print-time rules of the thesis' own G-code simulator (Mhatre 2019, Appendix III), exactly.

Table 6's minutes come from the MATLAB script of Appendix III (``../shared/seed``, the
"G-CODE SIMULATOR"). Its time rules, quoted from the appendix:

- the speeds: ``rotation_speed = 2400; print_speed = 1000; ztravel_speed = 600;`` (mm/min)
  and the start ``print_time = 0; xp = 0; yp = 0; zp = 0;``
- a line that starts ``G1 U`` (``if strncmp(gcode{1}{j},'G1 U',4)``): ``values = zeros(1,5);``
  its X and Y are read into it, then ``print_dist = sqrt((values(3)-xp).^2 +
  (values(4)-yp).^2); print_time = print_time + (print_dist/(rotation_speed/60)); xp =
  values(3); yp = values(4);`` -- the X/Y distance at 2400 mm/min; the turn of U itself costs
  nothing, and an X or Y the line does not write counts as 0 (the ``zeros``);
- a line that starts ``G1 X`` (``elseif strncmp(gcode{1}{j},'G1 X',4)``): ``values =
  zeros(1,7);`` ... ``print_dist = sqrt((values(2)-xp).^2 + (values(3)-yp).^2); print_time =
  print_time + (print_dist/(print_speed/60));`` -- the X/Y distance at 1000 mm/min whatever
  its E or F (a travel written ``G1 X`` too);
- a line that starts ``G1 Z`` (``elseif strncmp(gcode{1}{j},'G1 Z',4)``): ``z_val =
  line(4);`` ... ``z_dist = z_val - zp;  print_time = print_time + (z_dist/(ztravel_speed/60));
  zp = z_val;`` -- the (signed) Z distance at 600 mm/min; X/Y are not changed;
- every other line (``G0``, ``G1 E..``, ``G1 Y..``, ``G1 F..``, comments, M-codes) is skipped:
  no time, no change of ``xp``/``yp``/``zp``.

A line is read as the script reads it: ``sscanf(line, '%c %f %c %f ...')`` gives the numbers
and letters in turn (``G``, 1, ``X``, 12.5, ...; it stops at the first field that is not a
number, e.g. a ``;`` comment), and ``for i = 3:length(line) if strcmp(char(line(i)), 'X')
values(..) = line(i+1)`` takes the element after *every* element equal to a letter -- a
number too (88 reads as ``X``, as MATLAB's ``char(88)`` is 'X'), so ``X88`` is read as the
number after it. This module keeps that quirk: it is the script.

Applied to our programs, lines are taken as written: a program that writes its travels ``G0``
(mnslice's default) has them untimed by this model; the ``thesis`` strategy writes every
travel ``G1 U.. X.. Y..`` as the Perl post-processor (Appendix II) did, so they are timed.
Times per layer: the lines from one ``;LAYER_CHANGE`` to the next (the state carried over from
the lines before, as the script runs through the whole file); the lines before the first
layer are ``head_s``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: the script's speeds, mm/min (``rotation_speed``, ``print_speed``, ``ztravel_speed``)
ROTATION_SPEED = 2400.0
PRINT_SPEED = 1000.0
ZTRAVEL_SPEED = 600.0

_LAYER_MARK = ";LAYER_CHANGE"
# MATLAB's %f: an optional sign, digits with an optional point, an optional exponent
_FLOAT = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)")


@dataclass(frozen=True)
class MatlabTime:
    """``by_layer_s (L,)`` seconds per ``;LAYER_CHANGE`` block, ``head_s`` before the first,
    ``total`` the script's ``print_time`` at the end of the file."""

    by_layer_s: np.ndarray
    head_s: float
    total: float


def scan_fields(line: str) -> list:
    """``sscanf(line, '%c %f %c %f ...')``: letter, number, letter, number ... (a letter as
    its code, as MATLAB's array holds it); stops where a number does not follow."""
    out: list = []
    i, n = 0, len(line)
    while True:
        if out:                       # ' %c' skips white space (the first %c does not)
            while i < n and line[i].isspace():
                i += 1
        if i >= n:
            return out
        out.append(float(ord(line[i])))
        m = _FLOAT.match(line, i + 1)
        if m is None:
            return out
        out.append(float(m.group(1)))
        i = m.end()


def _values(fields: list, letters: str) -> dict:
    """The script's loop ``for i = 3:length(line)``: after each element equal to a letter's
    code, the next element is that letter's value (the last one wins; missing ones are 0)."""
    codes = {float(ord(c)): c for c in letters}
    vals = {c: 0.0 for c in letters}
    for i in range(2, len(fields) - 1):
        c = codes.get(fields[i])
        if c is not None:
            vals[c] = fields[i + 1]
    return vals


def line_times(lines) -> tuple[np.ndarray, np.ndarray]:
    """Seconds per line by the script's rules, and the mask of ``;LAYER_CHANGE`` lines."""
    t = np.zeros(len(lines))
    mark = np.zeros(len(lines), bool)
    xp = yp = zp = 0.0
    for j, line in enumerate(lines):
        head = line[:4]
        if head == "G1 U":
            v = _values(scan_fields(line), "UXYF")
            t[j] = np.hypot(v["X"] - xp, v["Y"] - yp) / (ROTATION_SPEED / 60.0)
            xp, yp = v["X"], v["Y"]
        elif head == "G1 X":
            v = _values(scan_fields(line), "XYZE:")
            t[j] = np.hypot(v["X"] - xp, v["Y"] - yp) / (PRINT_SPEED / 60.0)
            xp, yp = v["X"], v["Y"]
        elif head == "G1 Z":
            f = scan_fields(line)
            z = f[3] if len(f) > 3 else 0.0      # z_val = line(4)
            t[j] = (z - zp) / (ZTRAVEL_SPEED / 60.0)
            zp = z
        elif line.startswith(_LAYER_MARK):
            mark[j] = True
    return t, mark


def matlab_time(text: str) -> MatlabTime:
    """Time a program's text as Appendix III does, per layer."""
    lines = text.split("\n")
    t, mark = line_times(lines)
    starts = np.flatnonzero(mark)
    total = float(t.sum())
    if not len(starts):
        return MatlabTime(np.zeros(0), total, total)
    cum = np.r_[0.0, np.cumsum(t)]
    bounds = np.r_[starts, len(lines)]
    return MatlabTime(cum[bounds[1:]] - cum[bounds[:-1]], float(cum[starts[0]]), total)


def matlab_time_file(path: str | Path) -> MatlabTime:
    return matlab_time(Path(path).read_text(encoding="utf-8", errors="replace"))


def layer_breakdown(text: str, layer: int = 0) -> dict:
    """Seconds of one layer (its ``layer``-th ``;LAYER_CHANGE`` block) by the script's rules,
    per ``;TYPE:`` name of the lines (``"none"`` before the layer's first); a ``G1 U`` line (the
    travel to a pass) under ``"travel to <name>"``, the name of the next timed line after it."""
    lines = text.split("\n")
    t, mark = line_times(lines)
    starts = np.r_[np.flatnonzero(mark), len(lines)]
    out: dict = {}
    feature, travel = "none", 0.0
    for j in range(starts[layer], starts[layer + 1]):
        line = lines[j]
        if line.startswith(";TYPE:"):
            feature = line[6:].strip()
        elif line.startswith("G1 U"):
            travel += float(t[j])
        elif t[j]:
            out[feature] = out.get(feature, 0.0) + float(t[j])
            if travel:
                key = f"travel to {feature}"
                out[key] = out.get(key, 0.0) + travel
                travel = 0.0
    if travel:
        out["travel to none"] = out.get("travel to none", 0.0) + travel
    return out
