"""Read a program (contract or ordinary 3-axis G-code) into :class:`Program`.

One pass over the lines in plain Python with the common cases first (``G1`` words are split
with ``str.split`` and converted with ``float``; no regular expressions). Per-move values are
collected in flat lists and turned into numpy arrays once; layer and feature marks are stored
as change points and expanded with ``np.repeat``.

Rules (contract, section "Moves"): absolute positions (``G90``; ``G91`` is honoured), relative
extrusion (``M83``; ``M82`` absolute E is converted to relative, ``G92 E`` resets), ``F`` modal.
A foreign program (no ``; mnslice:contract`` line) gets one nozzle at 0,0.

Contract 2: ``G92 U`` renames U without a motion (the next row starts at the new name);
``;TYPES:`` lines give the run's nozzles their own features (``Moves.features``); the header's
``line_widths``, ``materials`` and plate ``parts``/``part`` lines are read into the header, and
``ProgramHeader.ended`` says whether the last line is ``; mnslice:end``
(:func:`cut_short_message`).
"""

from __future__ import annotations

import gc
import math
import multiprocessing
import re
from array import array
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mnslice.errors import GcodeError
from mnslice.features import FEATURE_NAMES

from .model import Moves, ProgramHeader

_CURA_TYPES = {
    "WALL-OUTER": "External perimeter",
    "WALL-INNER": "Perimeter",
    "SKIN": "Solid infill",
    "FILL": "Internal infill",
    "SKIRT": "Skirt/Brim",
    "SUPPORT": "Support material",
    "SUPPORT-INTERFACE": "Support material interface",
    "PRIME-TOWER": "Wipe tower",
}
_FEATURE_INDEX = {name: i for i, name in enumerate(FEATURE_NAMES)}
for _k, _v in _CURA_TYPES.items():
    _FEATURE_INDEX[_k] = _FEATURE_INDEX[_v]

_OTHER_FEATURE = _FEATURE_INDEX["Other"]
#: how a header line starts: ``; mnslice:KEY = VALUE``
HEADER_PREFIX = "; mnslice:"


@dataclass(frozen=True)
class Program:
    """A program read back.

    ``machine_limits`` holds what the program's M201/M203/M204/M205/M566 lines set, normalised
    to mm/s, mm/s^2 (U: deg/s, deg/s^2): keys ``max_feedrate``, ``max_acceleration``,
    ``max_jerk`` (each ``{axis letter: value}``), ``acceleration``, ``travel_acceleration``,
    ``retract_acceleration``, ``min_feedrate``, ``min_travel_feedrate`` (only those present).
    ``layers`` is ``[(index, z, height)]`` in file order; ``Moves.layer`` indexes this list.
    ``feature_names`` maps ``Moves.feature`` (:data:`mnslice.features.FEATURE_NAMES`).
    """

    header: ProgramHeader
    moves: Moves
    machine_limits: dict
    layers: list
    unknown_lines: int
    feature_names: tuple = FEATURE_NAMES
    flavor: str = "reprapfirmware"
    comments: dict = field(default_factory=dict)   # foreign "; key = value" lines
    source: str = ""
    line_count: int = 0
    first_layer: int = 0   # a chunk (:func:`iter_chunks`): the whole program's index of layers[0]
    first_row: int = 0     # ... and of its first move row

    @property
    def nozzles(self) -> int:
        return self.header.nozzles


#: the most nozzles a program may declare (a larger header count is refused before allocating)
MAX_NOZZLES = 64
#: the largest size of any X, Y, Z, U, E or F value (mm, degrees, mm/min): beyond it the
#: squares and sums of the estimate and the simulation would overflow long before
MAX_ABS = 1e9
#: the longest number text of one value (digits, sign, point, exponent)
MAX_NUMBER_CHARS = 64
#: distinct E words whose parsed values one scan keeps (beads of equal length repeat them)
E_WORDS_KEPT = 4096


def _shown(text: str, limit: int = 40) -> str:
    """``repr`` of a word for a one-line message, cut short when it is long."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


def _value_problem(v: float, lowest: float = -MAX_ABS) -> str | None:
    """Why ``v`` is no usable program value (None: it is): NaN/inf, beyond ``MAX_ABS``, below ``lowest``."""
    if not math.isfinite(v):
        return "not a finite number"
    if abs(v) > MAX_ABS:
        return f"out of range (beyond {MAX_ABS:g} in size)"
    if v < lowest:
        return "must not be negative"
    return None


def _number(word: str, text: str, line: int, lowest: float = -MAX_ABS) -> float:
    """One value ``text`` of G-code word ``word`` on ``line``, checked (:func:`_value_problem`)."""
    if len(text) > MAX_NUMBER_CHARS:
        raise GcodeError(f"number of {len(text)} characters in word {_shown(word)} "
                         f"(at most {MAX_NUMBER_CHARS})", line)
    try:
        v = float(text)
    except ValueError:
        raise GcodeError(f"bad number in word {_shown(word)}", line) from None
    if lowest <= v <= MAX_ABS:
        return v
    raise GcodeError(f"bad value in word {_shown(word)}: {_value_problem(v, lowest)}", line)


def _floats(text: str, line: int, key: str) -> list[float]:
    """The numbers of header line ``key`` (space or comma separated), each finite."""
    vals = text.replace(",", " ").split()
    try:
        out = [float(v) for v in vals if len(v) <= MAX_NUMBER_CHARS]
    except ValueError:
        out = []
    if len(out) != len(vals) or not all(abs(v) <= MAX_ABS for v in out):
        raise GcodeError(f"header {key}: not a list of finite numbers (each at most "
                         f"{MAX_ABS:g} in size): {_shown(text)}", line)
    return out


def _nozzle_count(keys: dict) -> int:
    """The header's ``nozzles`` (1 when absent), a whole number from 1 to ``MAX_NOZZLES``."""
    text, line = keys.get("nozzles", ("1", None))
    try:
        v = float(text)
    except ValueError:
        raise GcodeError(f"header nozzles: not a number: {_shown(text)}", line) from None
    if not (1 <= v <= MAX_NOZZLES and v == int(v)):
        raise GcodeError(f"header nozzles: {_shown(text)} is not a whole number "
                         f"from 1 to {MAX_NOZZLES}", line)
    return int(v)


def _make_header(keys: dict, comments: dict) -> ProgramHeader:
    if "contract" not in keys:
        def cfg(name, default):
            try:
                v = float(str(comments.get(name, "")).split(",")[0])
            except ValueError:
                return default
            return v if math.isfinite(v) and v > 0 else default
        return ProgramHeader(
            nozzles=1, offsets=np.zeros((1, 2)),
            nozzle_diameters=np.array([cfg("nozzle_diameter", 0.4)]),
            filament_diameter=cfg("filament_diameter", 1.75),
            line_width=cfg("perimeter_extrusion_width", 0.0) or 0.45,
            layer_height=cfg("layer_height", 0.2),
            first_layer_height=cfg("first_layer_height", cfg("layer_height", 0.2)),
            platform_radius=0.0,
            travel_limits=((-math.inf, math.inf), (-math.inf, math.inf)),
            transform=np.hstack([np.eye(3), np.zeros((3, 1))]),
            source="", contract=None, extra={})
    get = {k: v for k, (v, _) in keys.items()}
    ln = {k: n for k, (_, n) in keys.items()}

    def num(key, default=None, zero_ok=False):
        """Header number ``key`` (``default`` when absent): positive (or zero if ``zero_ok``)."""
        if key not in get:
            if default is None:
                raise GcodeError(f"contract header lacks '; mnslice:{key} = ...'", ln.get("contract"))
            return default
        vals = _floats(get[key], ln[key], key)
        if len(vals) != 1:
            raise GcodeError(f"header {key}: expected one number", ln[key])
        if vals[0] < 0 or (vals[0] == 0 and not zero_ok):
            raise GcodeError(f"header {key}: must be {'at least' if zero_ok else 'more than'} 0",
                             ln[key])
        return vals[0]

    contract = num("contract")
    if contract != int(contract):
        raise GcodeError(f"header contract: not a whole number: {get['contract']!r}", ln["contract"])
    contract = int(contract)
    n = _nozzle_count(keys)
    if "offsets" in get:
        offs = _floats(get["offsets"], ln["offsets"], "offsets")
        if len(offs) != 2 * n:
            raise GcodeError(f"header offsets: {len(offs) // 2} pairs for {n} nozzles", ln["offsets"])
        offsets = np.asarray(offs, float).reshape(n, 2)
    elif n == 1:
        offsets = np.zeros((1, 2))
    else:
        raise GcodeError("contract header lacks '; mnslice:offsets = ...'", ln.get("nozzles"))
    if "nozzle_diameters" in get:
        nd = np.asarray(_floats(get["nozzle_diameters"], ln["nozzle_diameters"], "nozzle_diameters"))
        if len(nd) == 1:
            nd = np.repeat(nd, n)
        if len(nd) != n:
            raise GcodeError(f"header nozzle_diameters: {len(nd)} values for {n} nozzles",
                             ln["nozzle_diameters"])
        if not (nd > 0).all():
            raise GcodeError("header nozzle_diameters: each must be more than 0",
                             ln["nozzle_diameters"])
    else:
        nd = np.full(n, 0.4)
    tl = ((-math.inf, math.inf), (-math.inf, math.inf))
    if "travel_limits" in get:
        v = _floats(get["travel_limits"], ln["travel_limits"], "travel_limits")
        if len(v) != 4:
            raise GcodeError("header travel_limits: expected 'x0,x1 y0,y1'", ln["travel_limits"])
        tl = ((v[0], v[1]), (v[2], v[3]))
    tf = np.hstack([np.eye(3), np.zeros((3, 1))])
    if "transform" in get:
        v = _floats(get["transform"], ln["transform"], "transform")
        if len(v) != 12:
            raise GcodeError("header transform: expected 12 numbers", ln["transform"])
        tf = np.asarray(v, float).reshape(3, 4)
    lh = num("layer_height", 0.2)
    line_widths = _line_widths(get, ln, n)
    materials = _materials(get, ln, n)
    parts = _plate_parts(get, ln)
    source = get.get("source", "")
    if parts:
        source, tf = parts[0]
    known = {"contract", "nozzles", "offsets", "nozzle_diameters", "filament_diameter",
             "line_width", "layer_height", "first_layer_height", "platform_radius",
             "travel_limits", "transform", "source", "line_widths", "materials", "parts", "part"}
    return ProgramHeader(
        nozzles=n, offsets=offsets, nozzle_diameters=nd,
        filament_diameter=num("filament_diameter", 1.75), line_width=num("line_width", 0.45),
        layer_height=lh, first_layer_height=num("first_layer_height", lh),
        platform_radius=num("platform_radius", 0.0, zero_ok=True), travel_limits=tl, transform=tf,
        source=source, contract=contract,
        extra={k: v for k, v in get.items() if k not in known},
        line_widths=line_widths, materials=materials, parts=parts)


def _line_widths(get: dict, ln: dict, n: int) -> np.ndarray | None:
    """Contract 2's ``line_widths`` (one positive width per nozzle), None when absent."""
    if "line_widths" not in get:
        return None
    w = np.asarray(_floats(get["line_widths"], ln["line_widths"], "line_widths"))
    if len(w) != n:
        raise GcodeError(f"header line_widths: {len(w)} values for {n} nozzles", ln["line_widths"])
    if not (w > 0).all():
        raise GcodeError("header line_widths: each must be more than 0", ln["line_widths"])
    return w


def _materials(get: dict, ln: dict, n: int) -> tuple[str, ...]:
    """Contract 2's ``materials`` (one name per nozzle), empty when absent."""
    if "materials" not in get:
        return ()
    names = tuple(get["materials"].split())
    if len(names) != n:
        raise GcodeError(f"header materials: {len(names)} names for {n} nozzles", ln["materials"])
    return names


def _plate_parts(get: dict, ln: dict) -> tuple[tuple[str, np.ndarray], ...]:
    """A plate's ``(source, (3, 4) transform)`` per part from ``parts`` and its ``part``
    lines (numbered from 1, in order); empty for a one-part program."""
    lines = get.get("part", [])
    if "parts" not in get:
        if lines:
            raise GcodeError("header has '; mnslice:part' lines but no '; mnslice:parts = N'",
                             lines[0][1])
        return ()
    if "transform" in get or "source" in get:
        raise GcodeError("header has both '; mnslice:parts' and a one-part transform/source "
                         "line", ln.get("transform", ln.get("source")))
    count = _floats(get["parts"], ln["parts"], "parts")
    if len(count) != 1 or count[0] != int(count[0]) or count[0] < 1:
        raise GcodeError(f"header parts: not a whole number of at least 1: {_shown(get['parts'])}",
                         ln["parts"])
    if len(lines) != int(count[0]):
        raise GcodeError(f"header parts: {int(count[0])} parts but {len(lines)} "
                         f"'; mnslice:part' lines", ln["parts"])
    out = []
    for k, (text, line) in enumerate(lines, start=1):
        words = text.split()
        if len(words) != 14 or words[0] != str(k):
            raise GcodeError(f"header part: expected '{k} SOURCE a11 a12 ... a34' (the part "
                             f"number, a name without spaces, 12 numbers): {_shown(text)}", line)
        tf = np.asarray(_floats(" ".join(words[2:]), line, "part"), float).reshape(3, 4)
        out.append((words[1], tf))
    return tuple(out)


def _mcode_words(words: list[str], line: int) -> dict:
    """``{letter: first value}`` of the words of an M-code or ``G92`` line, each checked."""
    return {w[0].upper(): _number(w, w[1:].split(":")[0], line) for w in words}


def _limits(mcodes: list, flavor: str) -> dict:
    """Normalise the collected M201/M203/M204/M205/M566 words (units per ``flavor``)."""
    lim: dict = {}
    rrf = flavor == "reprapfirmware"
    for code, w in mcodes:
        if code == "M201":
            lim.setdefault("max_acceleration", {}).update(
                {k: v for k, v in w.items() if k in "XYZUE"})
        elif code == "M203":
            scale = 1 / 60.0 if rrf else 1.0
            lim.setdefault("max_feedrate", {}).update(
                {k: v * scale for k, v in w.items() if k in "XYZUE"})
        elif code == "M566":
            lim.setdefault("max_jerk", {}).update(
                {k: v / 60.0 for k, v in w.items() if k in "XYZUE"})
        elif code == "M205":
            j = {k: v for k, v in w.items() if k in "XYZUE"}
            if j:
                lim.setdefault("max_jerk", {}).update(j)
            if not rrf:
                if "S" in w:
                    lim["min_feedrate"] = w["S"]
                if "T" in w:
                    lim["min_travel_feedrate"] = w["T"]
        elif code == "M204":
            if "S" in w and not rrf:  # legacy Marlin: S print + travel, T retract
                lim["acceleration"] = lim["travel_acceleration"] = w["S"]
                if "T" in w:
                    lim["retract_acceleration"] = w["T"]
            else:
                if "P" in w:
                    lim["acceleration"] = w["P"]
                if "S" in w:
                    lim["acceleration"] = lim["travel_acceleration"] = w["S"]
                if "T" in w:
                    lim["travel_acceleration"] = w["T"]
                if "R" in w:
                    lim["retract_acceleration"] = w["R"]
    return lim


def read_program(source: str | Path, *, text: str | None = None, jobs: int = 1) -> Program:
    """Read a program file (or ``text`` directly) into a :class:`Program`.

    ``jobs > 1`` scans runs of layers in that many forked processes when the program allows
    it (the same :class:`Program` as one process gives; see :func:`_read_parallel`).
    Raises :class:`GcodeError` (with the 1-based line) for a malformed word or header.
    """
    if text is None and Path(source).is_file():
        _check_file(Path(source))
    gc_was = gc.isenabled()
    gc.disable()        # millions of small objects: the cyclic GC would rescan them over and over
    try:
        if jobs > 1 and "fork" in multiprocessing.get_all_start_methods():
            body, name = text, ""
            if text is None:
                p = Path(source)
                name = str(p)
                if p.is_file() and PARALLEL_MIN_BYTES <= p.stat().st_size <= PARALLEL_MAX_BYTES:
                    body = p.read_text(encoding="utf-8", errors="replace")
            if body is not None:
                prog = _read_parallel(name, body, jobs)
                if prog is not None:
                    if text is None and body.endswith("\n"):  # a file's last newline ends a line
                        prog = replace(prog, line_count=prog.line_count - 1)
                    return _with_end(prog, source, text)
        return _with_end(_read(source, text), source, text)
    finally:
        if gc_was:
            gc.enable()


#: contract 2's last line: a program without it was cut short
END_LINE = "; mnslice:end"


def _tail(source, text: str | None, size: int = 4096) -> str:
    """The last ``size`` characters of the program (file or ``text``)."""
    if text is not None:
        return text[-size:]
    with open(source, "rb") as fh:
        fh.seek(0, 2)
        fh.seek(max(0, fh.tell() - size))
        return fh.read().decode("utf-8", errors="replace")


def _with_end(prog: Program, source, text: str | None) -> Program:
    """``prog`` with ``header.ended`` set for a contract-2 program: its last line (blank lines
    after it aside) is ``; mnslice:end``."""
    if prog.header.contract is None or prog.header.contract < 2:
        return prog
    return replace(prog, header=_ends_with_end_line(prog.header, _tail(source, text)))


def last_complete_layer(prog: Program) -> int | None:
    """The ``;LAYER:`` index of the last layer a cut-short program holds whole: its last
    layer when the end lines (``;TYPE:Custom`` after the last layer's moves) had begun, else
    the one before it (None when there is none)."""
    layers = prog.layers
    if not layers:
        return None
    custom = _FEATURE_INDEX["Custom"]
    mv = prog.moves
    last_rows = np.flatnonzero(mv.layer == len(layers) - 1)
    tail_started = len(last_rows) and mv.feature[last_rows[-1]] == custom
    k = len(layers) - 1 if tail_started else len(layers) - 2
    return int(layers[k][0]) if k >= 0 else None


def cut_short_message(prog: Program, name: str) -> str | None:
    """Why ``prog`` (a contract-2 program without its end line) is cut short; None if it is not."""
    if prog.header.ended is not False:
        return None
    return cut_short_text(name, last_complete_layer(prog))


def cut_short_text(name: str, layer: int | None) -> str:
    """The cut-short sentence for program ``name`` whose last complete layer is ``layer``."""
    where = "before its first complete layer" if layer is None else f"after layer {layer}"
    return f"{name} is cut short {where} (no '{END_LINE}' line)"


def _ends_with_end_line(header: ProgramHeader, tail: str) -> ProgramHeader:
    """``header`` with ``ended`` set from the file's ``tail`` text (contract 2 and later)."""
    if header.contract is None or header.contract < 2:
        return header
    return replace(header, ended=tail.rstrip().rsplit("\n", 1)[-1].strip() == END_LINE)


#: a file up to this size may be read whole for a parallel scan (larger ones are streamed)
PARALLEL_MAX_BYTES = 256 << 20
#: ... and a smaller text is not worth the processes
PARALLEL_MIN_BYTES = 1 << 20
#: lines after which a line's meaning depends on more than the position: relative moves,
#: absolute E, inches (a G92/G28 sets the position outright: those are fine)
_STATEFUL = re.compile(r"\n[ \t]*(?:[Nn]\d+[ \t]+)?(?:[Gg]0*91|[Mm]0*82|[Gg]20)\b")
_LAYER_START = "\n;LAYER_CHANGE\n"
_PIECES: list = []  # [text, bounds]: what a forked scan worker reads (set before forking)


def _scan_piece(args: tuple[int, int]) -> _Raw | None:
    """Scan piece ``k``; None on a malformed line (the one-process read then names its line)."""
    k, n = args
    gc.disable()
    try:
        text, bounds = _PIECES
        return _scan(iter(text[bounds[k]:bounds[k + 1] - 1].split("\n")), n, _UNKNOWN)
    except GcodeError:
        return None


def _read_parallel(name: str, text: str, jobs: int) -> Program | None:
    """Scan runs of layers in ``jobs`` forked processes and join them (:func:`_join`).

    Only for a program whose layers (from the first ``;LAYER_CHANGE``) hold no line whose
    meaning depends on more than the current position (``G91``, ``M82``, ``G20``) and whose
    start leaves absolute positions and relative E: then a run of layers scanned from an
    unknown position gives the same rows once its first position is filled in (a ``G92`` or
    ``G28`` that leaves an axis unknown sends the program back to the one-process read).
    Returns None (scan it in one process) otherwise, or when it is too small to pay.
    """
    global _PIECES
    cut = text.find(_LAYER_START)
    if cut < 0 or len(text) < PARALLEL_MIN_BYTES:
        return None
    keys, n = _header(name, text[: 1 << 16])
    head = _scan(iter(text[:cut].split("\n")), n, _START)
    if not head.state[5] or head.state[6] or _STATEFUL.search(text, cut):
        return None
    count = 2 * jobs
    bounds = [cut + 1]
    for k in range(1, count):
        nxt = text.find(_LAYER_START, max(bounds[-1], cut + 1 + (len(text) - cut) * k // count))
        if nxt < 0:
            break
        if nxt + 1 > bounds[-1]:
            bounds.append(nxt + 1)
    bounds.append(len(text) + 1)
    _PIECES = [text, bounds]  # piece k: text[bounds[k]:bounds[k + 1] - 1] (without its last newline)
    count = len(bounds) - 1
    try:
        with multiprocessing.get_context("fork").Pool(min(jobs, count)) as pool:
            raws = pool.map(_scan_piece, [(k, n) for k in range(count)], chunksize=1)
    finally:
        _PIECES = []
    if any(r is None for r in raws):
        return None
    return _assemble(name, keys, [head] + raws)


def _read(source, text) -> Program:
    name = ""
    fh = None
    if text is None:
        p = Path(source)
        name = str(p)
        try:
            fh = open(p, encoding="utf-8", errors="replace")
            head = fh.read(1 << 16)
            fh.seek(0)
        except OSError as err:
            raise GcodeError(f"cannot read program {p}: {err.strerror or err}") from None
        line_iter = fh  # streamed: a 5-million-line file never becomes a list of lines
    else:
        head = text[: 1 << 16]
        line_iter = iter(text.split("\n"))
    try:
        return _parse(name, head, line_iter)
    finally:
        if fh is not None:
            fh.close()


def _parse(name: str, head: str, line_iter) -> Program:
    keys, n = _header(name, head)
    raw = _scan(line_iter, n, _START)
    return _assemble(name, keys, [raw])


def _header(name: str, head: str) -> tuple[dict, int]:
    """The ``; mnslice:`` keys of a program's first 64 KiB and its nozzle count."""
    if "\x00" in head[:4096] or "\ufffd" in head[:4096] or head.lstrip().startswith("solid "):
        raise GcodeError(f"not a G-code program: {name or 'text'} (binary or mesh data)")
    lines = head.split("\n")
    if HEADER_PREFIX not in head and \
            not any(ln.lstrip()[:1] in ("G", "g", "M", "m", "T", "t") for ln in lines):
        raise GcodeError(f"not a G-code program: {name or 'text'} (no G, M or T commands)")

    # --- header first: the nozzle count decides how E words parse
    keys: dict = {}
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s:
            continue
        if s.startswith(";"):
            body = s[1:].strip()
            if body.startswith("mnslice:") and "=" in body:
                k, _, v = body[8:].partition("=")
                if k.strip() == "part":           # a plate's part lines: every one of them
                    keys.setdefault("part", ([], i + 1))[0].append((v.strip(), i + 1))
                else:
                    keys.setdefault(k.strip(), (v.strip(), i + 1))
            continue
        c = s.split(None, 1)[0].upper()
        if c in ("G0", "G1", "G2", "G3"):
            break
    return keys, _nozzle_count(keys) if "contract" in keys else 1


class _State(NamedTuple):
    """The reader's modal state between lines."""

    x: float
    y: float
    z: float
    u: float
    f: float
    abs_pos: bool       # G90 (True) / G91
    abs_e: bool         # M82 (True) / M83
    epos: tuple | None  # absolute E position per drive (None: all 0)
    layer_open: bool    # a layer marker came and no move yet


#: the reader's state before the first line: position, feed, modes, E position, layer open
_START = _State(0.0, 0.0, 0.0, 0.0, 0.0, True, False, None, False)
#: "not known yet": a NaN of its own bit pattern, so that a run of layers scanned on its own
#: (:func:`_read_parallel`) tells the position it does not know from a NaN the program wrote
_UNSET_BITS = 0x7FF8_0000_0000_0BAD
_UNSET = float(np.array(_UNSET_BITS, dtype=np.int64).view(np.float64))
#: ... the state a run of layers scanned on its own starts with: position and feed unknown
_UNKNOWN = _State(_UNSET, _UNSET, _UNSET, _UNSET, _UNSET, True, False, None, False)


def _is_unset(a: np.ndarray) -> np.ndarray:
    """``a`` (float) -> bool of the same shape: the value is ``_UNSET``."""
    return a.view(np.int64) == _UNSET_BITS


@dataclass
class _Raw:
    """What one run of :func:`_scan` collected (rows, marks and the state it ended in)."""

    ends: array = field(default_factory=lambda: array("d"))
    es: array = field(default_factory=lambda: array("d"))
    feeds: array = field(default_factory=lambda: array("d"))
    line_no: array = field(default_factory=lambda: array("q"))
    dwells: dict = field(default_factory=dict)
    resets: dict = field(default_factory=dict)   # row -> position set by G92/G28 before that row
    rapids: list = field(default_factory=list)
    feat_marks: list = field(default_factory=list)
    layer_marks: list = field(default_factory=list)
    layers: list = field(default_factory=list)
    mcodes: list = field(default_factory=list)
    comments: dict = field(default_factory=dict)
    unknown: int = 0
    line_count: int = 0
    state: tuple = _START
    #: ``;TYPES:`` lines: (row, index in ``feat_marks`` of the next ``;TYPE:``, per-nozzle names)
    types_marks: list = field(default_factory=list)
    fw_retracts: list = field(default_factory=list)  # (row, +1 G11 / -1 G10): firmware retraction
    #: a ``;LAYER_CHANGE`` / ``;LAYER:`` marker came: the layers are those (PrusaSlicer's verbose
    #: programs also say ``; move to next layer (N)``)
    marked: bool = False

    def add_row(self, st: _State, e: tuple, line: int) -> None:
        """One move row ending at ``st``'s position with E values ``e``, feed ``st.f``."""
        self.ends.extend((st.x, st.y, st.z, st.u))
        self.es.extend(e)
        self.feeds.append(st.f)
        self.line_no.append(line)


# ----------------------------------------------------------------------------- comments
def _comment(raw: str, line: int, out: _Raw, layer_open: bool) -> bool:
    """Note a comment line's marker (``;TYPE:``, ``;LAYER_CHANGE``, ``;Z:``, ``;HEIGHT:``,
    ``;LAYER:``, ``; key = value``); returns whether a layer is open after it."""
    row = len(out.feeds)
    layers = out.layers
    if raw.startswith(";TYPE:"):
        out.feat_marks.append((row, _FEATURE_INDEX.get(raw[6:].strip(), _OTHER_FEATURE)))
    elif raw.startswith(";TYPES:"):
        out.types_marks.append((row, len(out.feat_marks), raw[7:].rstrip("\r\n"), line))
    elif raw.startswith(";LAYER_CHANGE"):
        layers.append([len(layers), math.nan, math.nan])
        out.layer_marks.append((row, len(layers) - 1))
        out.marked = True
        return True
    elif raw.startswith(";Z:"):
        if layers:
            layers[-1][1] = _number(raw.strip(), raw[3:].strip(), line)
    elif raw.startswith(";HEIGHT:"):
        # the layer's own (the first); PrusaSlicer writes bridges' bead heights after it
        if layers and math.isnan(layers[-1][2]):
            layers[-1][2] = _number(raw.strip(), raw[8:].strip(), line)
    elif raw.startswith(";LAYER:"):
        idx = int(_number(raw.strip(), raw[7:].strip(), line))
        out.marked = True
        if layer_open and layers:
            layers[-1][0] = idx
        else:                       # Cura-style: ;LAYER:n alone opens a layer
            layers.append([idx, math.nan, math.nan])
            out.layer_marks.append((row, len(layers) - 1))
    elif raw.startswith("; ") and " = " in raw and not raw.startswith(HEADER_PREFIX):
        k, _, v = raw[2:].partition(" = ")
        out.comments[k.strip()] = v.strip()
    return layer_open


#: Slic3r 1.3's layer change (``--gcode-comments``): ``G1 Z.. F.. ; move to next layer (N)``
_SLIC3R_LAYER = "; move to next layer ("


def _slic3r_layer(note: str, z: float, line: int, out: _Raw) -> None:
    """Open layer ``N`` of a Slic3r 1.3 layer change's comment ``note`` at height ``z`` (its
    move, the next row, is the layer's first); nothing where layer markers came (``marked``)."""
    if out.marked:
        return
    k = note.find(_SLIC3R_LAYER) + len(_SLIC3R_LAYER)
    idx = int(_number(note.strip(), note[k:note.find(")", k)].strip(), line))
    out.layers.append([idx, z, math.nan])
    out.layer_marks.append((len(out.feeds), len(out.layers) - 1))


# ----------------------------------------------------------------------------- rare commands
def _dwell(st: _State, parts: list[str], line: int, out: _Raw) -> _State:
    """``G4 P<ms>`` / ``S<s>``: a row that stands still for that long."""
    t = 0.0
    for w in parts[1:]:
        if w[0] in "Pp":
            t += _number(w, w[1:], line, 0.0) / 1000.0
        elif w[0] in "Ss":
            t += _number(w, w[1:], line, 0.0)
    out.dwells[len(out.feeds)] = t
    out.add_row(st, (0.0,) * len(st.epos), line)
    return st


def _set_position(st: _State, parts: list[str], line: int, out: _Raw) -> _State:
    """``G92``: set the position (no words: every axis and drive to 0) without a motion."""
    n = len(st.epos)
    w = _mcode_words(parts[1:], line)
    if not w:
        st = st._replace(x=0.0, y=0.0, z=0.0, u=0.0, epos=(0.0,) * n)
    st = st._replace(**{k.lower(): w[k] for k in "XYZU" if k in w})
    if "E" in w:
        word = parts[[p[0].upper() for p in parts].index("E")]
        vv = [_number(word, v, line) for v in word[1:].split(":")]
        st = st._replace(epos=tuple((vv * n)[:n] if len(vv) == 1 else (vv + [0.0] * n)[:n]))
    out.resets[len(out.feeds)] = (st.x, st.y, st.z, st.u)
    return st


def _home(st: _State, parts: list[str], line: int, out: _Raw) -> _State:
    """``G28 [X] [Y] [Z] [U]``: those axes (no words: X, Y and Z) to 0."""
    axes = [p[0].upper() for p in parts[1:]]
    st = st._replace(**{k.lower(): 0.0 for k in "XYZ" if not axes or k in axes})
    if "U" in axes:
        st = st._replace(u=0.0)
    out.resets[len(out.feeds)] = (st.x, st.y, st.z, st.u)
    return st


def _mode(**change):
    """A handler that switches a mode (``G90``/``G91``, ``M82``/``M83``)."""
    return lambda st, parts, line, out: st._replace(**change)


def _machine_limit(code: str):
    """A handler that keeps a limit M-code's words for :func:`_limits`."""
    def handle(st: _State, parts: list[str], line: int, out: _Raw) -> _State:
        out.mcodes.append((code, _mcode_words(parts[1:], line)))
        return st
    return handle


def _arc(clockwise: bool):
    """A handler for ``G2`` (clockwise) / ``G3``: the arc to the end point (``X Y [Z] [E] [F]``)
    around the centre ``I J`` (from the start) or of radius ``R`` (negative: the long way), read as
    chords within ``ARC_TOL`` of it (a helix when Z changes); E is spread evenly along it."""
    def handle(st: _State, parts: list[str], line: int, out: _Raw) -> _State:
        geo = {w[0].upper(): _number(w, w[1:], line) for w in parts[1:] if w[0] in "IJRPijrp"}
        rest = [w for w in parts if w[0] not in "IJRPijrp"]
        n = len(st.epos)
        (x, y, z, u, f), epos, ev, _, _ = _move_words(rest, n, line, (st.x, st.y, st.z, st.u, st.f),
                                                       st.abs_pos, st.abs_e, st.epos)
        pts = _arc_points(st.x, st.y, x, y, geo, clockwise, line)
        k = len(pts)
        e = tuple(v / k for v in ev) if ev is not None else (0.0,) * n
        for j, (px, py) in enumerate(pts, 1):
            out.add_row(st._replace(x=px, y=py, z=st.z + (z - st.z) * j / k, u=u, f=f), e, line)
        return st._replace(x=x, y=y, z=z, u=u, f=f, epos=epos, layer_open=False)
    return handle


def _arc_points(x0: float, y0: float, x1: float, y1: float, geo: dict, clockwise: bool,
                line: int) -> list[tuple[float, float]]:
    """The chord ends of an arc from ``(x0, y0)`` to ``(x1, y1)``, the last exactly the end."""
    from mnslice.tolerances import ARC_TOL

    if "I" in geo or "J" in geo:
        cx, cy = x0 + geo.get("I", 0.0), y0 + geo.get("J", 0.0)
    elif "R" in geo:
        r = geo["R"]
        mx, my, dx, dy = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
        chord = math.hypot(dx, dy)
        if chord == 0.0 or abs(r) < chord / 2 - 1e-6:
            raise GcodeError(f"arc radius R{r:g} is shorter than half its chord", line)
        h = math.sqrt(max(r * r - chord * chord / 4, 0.0))
        side = 1.0 if (r > 0) != clockwise else -1.0   # the centre left of the chord (short way CCW)
        cx, cy = mx - side * h * dy / chord, my + side * h * dx / chord
    else:
        raise GcodeError("arc without I/J or R", line)
    r = math.hypot(x0 - cx, y0 - cy)
    a0, a1 = math.atan2(y0 - cy, x0 - cx), math.atan2(y1 - cy, x1 - cx)
    sweep = (a0 - a1) if clockwise else (a1 - a0)
    sweep %= 2 * math.pi
    if sweep < 1e-12:
        sweep = 2 * math.pi   # end on the start: a full circle
    step = 2 * math.acos(max(-1.0, 1 - ARC_TOL / r)) if r > ARC_TOL else math.pi
    k = min(max(1, math.ceil(sweep / step)), 10_000)
    sgn = -1.0 if clockwise else 1.0
    pts = [(cx + r * math.cos(a0 + sgn * sweep * j / k), cy + r * math.sin(a0 + sgn * sweep * j / k))
           for j in range(1, k)]
    return pts + [(x1, y1)]


def _firmware_retract(sign: int):
    """A handler for ``G10`` (retract, ``sign`` -1) / ``G11`` (prime, +1) without words: an
    E-only row whose length and speed come from the program's config block (:func:`_assemble`);
    ``G10`` with words (``G10 P.. L..``: tool offsets, temperatures) is no retraction."""
    def handle(st: _State, parts: list[str], line: int, out: _Raw) -> _State:
        if len(parts) == 1:
            out.fw_retracts.append((len(out.feeds), sign))
            out.add_row(st, (0.0,) * len(st.epos), line)
        return st
    return handle


def _config_number(comments: dict, key: str, default: float) -> float:
    """The first value of a config-block line ``; key = a,b`` (``default`` when absent or bad)."""
    try:
        v = float(str(comments.get(key, "")).split(",")[0].strip().rstrip("%"))
    except ValueError:
        return default
    return v if math.isfinite(v) and 0 <= v <= MAX_ABS else default


def _firmware_retractions(raw: _Raw, comments: dict, e: np.ndarray, feed: np.ndarray) -> None:
    """Fill the ``G10``/``G11`` rows: the config block's ``retract_length`` (1 mm when absent)
    at ``retract_speed`` (35 mm/s); a prime adds ``retract_restart_extra`` at
    ``deretract_speed`` (0 or absent: the retract speed)."""
    length = _config_number(comments, "retract_length", 1.0)
    speed = _config_number(comments, "retract_speed", 35.0)
    extra = _config_number(comments, "retract_restart_extra", 0.0)
    prime_speed = _config_number(comments, "deretract_speed", 0.0) or speed
    for row, sign in raw.fw_retracts:
        e[row] = -length if sign < 0 else length + extra
        feed[row] = 60.0 * (speed if sign < 0 else prime_speed)


#: config-block keys (PrusaSlicer / SuperSlicer) -> the limit each sets: (limit, axis or None)
_CONFIG_LIMITS = {
    **{f"machine_max_acceleration_{a.lower()}": ("max_acceleration", a) for a in "XYZE"},
    **{f"machine_max_feedrate_{a.lower()}": ("max_feedrate", a) for a in "XYZE"},
    **{f"machine_max_jerk_{a.lower()}": ("max_jerk", a) for a in "XYZE"},
    "machine_max_acceleration_extruding": ("acceleration", None),
    "machine_max_acceleration_travel": ("travel_acceleration", None),
    "machine_max_acceleration_retracting": ("retract_acceleration", None),
    "machine_min_extruding_rate": ("min_feedrate", None),
    "machine_min_travel_rate": ("min_travel_feedrate", None),
}


def _config_limits(comments: dict) -> dict:
    """The machine limits a foreign program's own config block states (its first, "normal"
    mode values; ``machine_limits_usage = ignore`` states none), in :func:`_limits`' form.
    A travel acceleration of 0 means the printing one (PrusaSlicer's rule)."""
    if comments.get("machine_limits_usage", "") == "ignore":
        return {}
    lim: dict = {}
    for key, (name, axis) in _CONFIG_LIMITS.items():
        if key not in comments:
            continue
        v = _config_number(comments, key, math.nan)
        if math.isnan(v):
            continue
        if axis is None:
            lim[name] = v
        else:
            lim.setdefault(name, {})[axis] = v
    if lim.get("travel_acceleration") == 0.0:
        if "acceleration" in lim:
            lim["travel_acceleration"] = lim["acceleration"]
        else:
            del lim["travel_acceleration"]
    return lim


def _with_config_limits(lim: dict, comments: dict) -> dict:
    """The program's M-code limits ``lim`` over its config block's (:func:`_config_limits`)."""
    base = _config_limits(comments)
    for k, v in lim.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return base


#: the machine-limit M-codes the reader keeps (normalised by :func:`_limits`)
LIMIT_CODES = ("M201", "M203", "M204", "M205", "M566")
#: every command other than G0/G1 the reader understands: upper-case code -> handler
_COMMANDS = {
    "G4": _dwell, "G04": _dwell, "G92": _set_position, "G28": _home,
    "G90": _mode(abs_pos=True), "G91": _mode(abs_pos=False),
    "M82": _mode(abs_e=True), "M83": _mode(abs_e=False),
    "G21": lambda st, parts, line, out: st,   # millimetres: what the reader assumes anyway
    **{code: _machine_limit(code) for code in LIMIT_CODES},
    "G2": _arc(True), "G02": _arc(True), "G3": _arc(False), "G03": _arc(False),
    "G10": _firmware_retract(-1), "G11": _firmware_retract(1),
}


# ----------------------------------------------------------------------------- moves
def _move_words(parts: list[str], n: int, line: int, pos: tuple, abs_pos: bool, abs_e: bool,
                epos: tuple) -> tuple:
    """The words of a ``G0``/``G1`` line from position and feed ``pos`` ``(x, y, z, u, f)``:
    ``(pos after, E position after, E values or None, moved, unknown words)``; E values are
    relative (an ``M82`` program's absolute E is turned into the change)."""
    x, y, z, u, f = pos
    ev = None
    moved = False
    unknown = 0
    for w in parts[1:]:
        k = w[0]
        if k == "E":
            vs = w[1:].split(":") if n > 1 else (w[1:],)
            if len(vs) != n:
                raise GcodeError(f"E word {_shown(w)} has {len(vs)} value(s) for {n} nozzles", line)
            ev = tuple([_number(w, v, line) for v in vs])
        elif k == "F":
            f = _number(w, w[1:], line, 0.0)
        elif k in "XYZU":
            v = _number(w, w[1:], line)
            if k == "X":
                x = v if abs_pos else x + v
            elif k == "Y":
                y = v if abs_pos else y + v
            elif k == "Z":
                z = v if abs_pos else z + v
            else:
                u = v if abs_pos else u + v
            moved = True
        else:
            kk = k.upper()
            if kk != k and kk in "XYZUEF":
                raise GcodeError(f"lower-case word {_shown(w)} is not supported", line)
            unknown += 1
    if ev is not None and abs_e:
        ev, epos = tuple(v - p for v, p in zip(ev, epos)), ev
    return (x, y, z, u, f), epos, ev, moved, unknown


def _scan(line_iter, n: int, state: _State) -> _Raw:
    """One pass over ``line_iter`` for an ``n``-nozzle program, from ``state`` (``_START``).

    The usual print move ``G1 X Y E [F]`` is parsed inline into flat C arrays (a 5-million-
    line program stays small); any other G0/G1 goes through :func:`_move_words`, comments
    through :func:`_comment` and every other command through its handler in ``_COMMANDS``.
    """
    out = _Raw()
    x, y, z, u, f, abs_pos, abs_e, epos, layer_open = state
    epos = (0.0,) * n if epos is None else tuple(epos)
    zeros = (0.0,) * n
    unknown = 0
    ends_extend = out.ends.extend
    es_extend = out.es.extend
    feeds_append = out.feeds.append
    line_append = out.line_no.append
    rapids_append = out.rapids.append
    max_chars = MAX_NUMBER_CHARS
    e_words: dict[str, tuple] = {}   # an E word's values (a program repeats a few hundred)

    i = 0
    for i, raw in enumerate(line_iter, 1):
        if not raw:
            continue
        if raw[0] == ";":
            layer_open = _comment(raw, i, out, layer_open)
            continue
        j = raw.find(";")
        code = raw[:j] if j >= 0 else raw
        parts = code.split()
        if not parts:
            continue
        np_ = len(parts)
        if (np_ == 4 or np_ == 5) and parts[0] == "G1" and abs_pos and not abs_e and \
                (len(code) <= max_chars or _numbers_short(parts)):
            # fast path for the usual print move: G1 X.. Y.. E.. [F..]
            px, py, pe = parts[1], parts[2], parts[3]
            pf = parts[4] if np_ == 5 else "F"
            if px[0] == "X" and py[0] == "Y" and pe[0] == "E" and pf[0] == "F":
                ev = e_words.get(pe)
                if ev is None:
                    vs = pe[1:].split(":")
                    if len(vs) == n:
                        try:
                            ev = tuple(map(float, vs))
                        except ValueError:
                            pass   # the general path below names the bad word
                        else:
                            if len(e_words) >= E_WORDS_KEPT:
                                e_words.clear()
                            e_words[pe] = ev
                if ev is not None:
                    try:
                        fx, fy = float(px[1:]), float(py[1:])
                        ff = float(pf[1:]) if np_ == 5 else f
                    except ValueError:
                        ev = None   # the general path below names the bad word
                    if ev is not None:
                        x, y, f = fx, fy, ff
                        layer_open = False
                        ends_extend((x, y, z, u))
                        es_extend(ev)
                        feeds_append(f)
                        line_append(i)
                        continue
        cmd = parts[0]
        if cmd[0] == "N" or cmd[0] == "n":       # line number word
            parts = parts[1:]
            if not parts:
                continue
            cmd = parts[0]
            if parts[-1][0] == "*":
                parts = parts[:-1]
        if cmd in _MOVES:
            (x, y, z, u, f), epos, ev, moved, words = _move_words(parts, n, i, (x, y, z, u, f),
                                                                  abs_pos, abs_e, epos)
            unknown += words
            if j >= 0 and _SLIC3R_LAYER in raw:
                _slic3r_layer(raw[j:], z, i, out)
            if moved or ev is not None:
                layer_open = False
                ends_extend((x, y, z, u))
                es_extend(ev if ev is not None else zeros)
                feeds_append(f)
                line_append(i)
                if cmd[1] == "0":
                    rapids_append(len(out.feeds) - 1)
            continue
        handler = _COMMANDS.get(cmd.upper())
        if handler is None:
            unknown += 1
            continue
        st = handler(_State(x, y, z, u, f, abs_pos, abs_e, epos, layer_open), parts, i, out)
        x, y, z, u, f, abs_pos, abs_e, epos, layer_open = st

    out.unknown, out.line_count = unknown, i
    out.state = _State(x, y, z, u, f, abs_pos, abs_e, epos, layer_open)
    return out


def _assemble(name: str, keys: dict, pieces: list[_Raw]) -> Program:
    """Rows and marks of consecutive scans -> :class:`Program`. A piece after the first was
    scanned from an unknown position and feed (NaN): those take the last piece's values."""
    raw = pieces[0] if len(pieces) == 1 else _join(pieces)
    ends, es, feeds, line_no = raw.ends, raw.es, raw.feeds, raw.line_no
    dwells, resets, rapids = raw.dwells, raw.resets, raw.rapids
    feat_marks, layer_marks, layers = raw.feat_marks, raw.layer_marks, raw.layers
    mcodes, comments, unknown, i = raw.mcodes, raw.comments, raw.unknown, raw.line_count
    header = _make_header(keys, comments)
    nz = header.nozzles
    m = len(feeds)
    end = np.frombuffer(ends, dtype=float).reshape(m, 4).copy() if isinstance(ends, array) else ends
    start = np.empty_like(end)
    if m:
        start[0] = 0.0
        start[1:] = end[:-1]
        # G92 / G28 set the position without a motion: that row starts where they put it
        for r, pos in resets.items():
            if r < m:
                start[r] = pos
    e = (np.frombuffer(es, dtype=float).copy() if isinstance(es, array) else es).reshape(m, nz)
    feed = np.frombuffer(feeds, dtype=float).copy() if isinstance(feeds, array) else feeds
    line = np.frombuffer(line_no, dtype=np.int64).copy() if isinstance(line_no, array) else line_no
    _check_values(end, e, feed, line)
    if raw.fw_retracts:
        _firmware_retractions(raw, comments, e, feed)
    dwell = np.zeros(m)
    if dwells:
        idx = np.fromiter(dwells.keys(), int)
        dwell[idx] = np.fromiter(dwells.values(), float)
    rapid = np.zeros(m, dtype=bool)
    if rapids:
        rapid[np.asarray(rapids)] = True
    layer = _expand(layer_marks, m)
    feature = _expand(feat_marks, m)
    # layer z / height fallbacks (Cura has no ;Z: / ;HEIGHT:)
    for li, L in enumerate(layers):
        if math.isnan(L[1]):
            rows = np.flatnonzero(layer == li)
            L[1] = float(end[rows, 2].max()) if len(rows) else math.nan
    for li, L in enumerate(layers):
        if math.isnan(L[2]):
            prev = layers[li - 1][1] if li else 0.0
            L[2] = L[1] - prev if not math.isnan(L[1]) else math.nan
    flavor = "reprapfirmware"
    if header.contract is None:
        fl = comments.get("gcode_flavor", "")
        if fl in ("reprapfirmware",) or any(c == "M566" for c, _ in mcodes):
            flavor = "reprapfirmware"
        elif fl in ("marlin", "marlinlegacy"):
            flavor = "marlinlegacy"
        else:
            flavor = "marlin2" if fl in ("marlin2", "") else fl
    features = _nozzle_features(raw.types_marks, feat_marks, feature, nz)
    moves = Moves(start=start, end=end, e=e, feed=feed, dwell=dwell, layer=layer,
                  feature=feature, rapid=rapid, line=line, features=features)
    return Program(header=header, moves=moves,
                   machine_limits=_with_config_limits(_limits(mcodes, flavor), comments),
                   layers=[tuple(L) for L in layers], unknown_lines=unknown,
                   feature_names=FEATURE_NAMES, flavor=flavor, comments=comments,
                   source=name, line_count=i)




def _nozzle_features(types_marks: list, feat_marks: list, feature: np.ndarray,
                     n: int) -> np.ndarray | None:
    """``(m, n)`` int16 each nozzle's feature from the ``;TYPES:`` lines (a run from its
    ``;TYPES:`` line to the next ``;TYPE:``; an empty name: the run's ``;TYPE:``), None when
    there is none."""
    if not types_marks:
        return None
    m = len(feature)
    out = np.repeat(feature.astype(np.int16)[:, None], n, axis=1)
    for row, nxt, text, line in types_marks:
        names = text.split("|")
        if len(names) != n:
            raise GcodeError(f";TYPES: line has {len(names)} names for {n} nozzles", line)
        end = feat_marks[nxt][0] if nxt < len(feat_marks) else m
        for k, name in enumerate(names):
            name = name.strip()
            if name:
                out[row:end, k] = _FEATURE_INDEX.get(name, _OTHER_FEATURE)
    return out


def _check_values(end: np.ndarray, e: np.ndarray, feed: np.ndarray, line: np.ndarray) -> None:
    """Refuse a NaN, infinite or too large X/Y/Z/U (``end`` ``(m, 4)``) or E (``e`` ``(m, n)``),
    or such or a negative F (``feed`` ``(m,)``), naming the first row's line (``line`` ``(m,)``).

    The words the general path reads are checked as they are read (:func:`_number`); this
    checks what the fast path read, vectorised, and maps the first bad row to its line.
    """
    if len(line) == 0:
        return
    lo, hi = np.minimum(end.min(), e.min()), np.maximum(end.max(), e.max())  # NaN stays NaN
    if -MAX_ABS <= lo and hi <= MAX_ABS and 0 <= feed.min() and feed.max() <= MAX_ABS:
        return
    bad_end = ~(np.abs(end) <= MAX_ABS)
    bad_e = ~(np.abs(e) <= MAX_ABS)
    bad_f = ~((feed >= 0) & (feed <= MAX_ABS))
    row = int(np.argmax(bad_end.any(axis=1) | bad_e.any(axis=1) | bad_f))
    lowest = -MAX_ABS
    if bad_end[row].any():
        col = int(np.argmax(bad_end[row]))
        word, v = "XYZU"[col] + f"{end[row, col]:g}", end[row, col]
    elif bad_e[row].any():
        word = "E" + ":".join(f"{v:g}" for v in e[row])
        v = e[row, int(np.argmax(bad_e[row]))]
    else:
        word, v, lowest = f"F{feed[row]:g}", feed[row], 0.0
    problem = _value_problem(float(v), lowest)
    raise GcodeError(f"bad value in word {_shown(word)}: {problem}", int(line[row]))


def _join(pieces: list[_Raw]) -> _Raw:
    """Consecutive scans as one: row, line and layer indices offset; the NaN position and
    feed a later piece starts with filled from where the piece before it ended."""
    ends = np.concatenate([np.frombuffer(p.ends, dtype=float) for p in pieces]).reshape(-1, 4)
    feeds = np.concatenate([np.frombuffer(p.feeds, dtype=float) for p in pieces])
    es = np.concatenate([np.frombuffer(p.es, dtype=float) for p in pieces])
    rows = np.cumsum([0] + [len(p.feeds) for p in pieces])
    lines = np.cumsum([0] + [p.line_count for p in pieces])
    n_layers = np.cumsum([0] + [len(p.layers) for p in pieces])
    line_no = np.concatenate([np.frombuffer(p.line_no, dtype=np.int64) + lines[k]
                              for k, p in enumerate(pieces)])
    before = pieces[0].state[:5]  # x, y, z, u, f where the previous piece ended
    for k in range(1, len(pieces)):
        lo, hi = rows[k], rows[k + 1]
        for col, value in enumerate(before):
            seg = ends[lo:hi, col] if col < 4 else feeds[lo:hi]
            seg[_is_unset(seg)] = value
        after = np.array(pieces[k].state[:5])
        before = tuple(np.where(_is_unset(after), before, after).tolist())
    dwells, resets, comments = {}, {}, {}
    rapids, feat_marks, layer_marks, layers, mcodes = [], [], [], [], []
    types_marks, n_feats = [], 0
    for k, p in enumerate(pieces):
        r0 = int(rows[k])
        dwells.update({r + r0: v for r, v in p.dwells.items()})
        resets.update({r + r0: v for r, v in p.resets.items()})
        rapids += [r + r0 for r in p.rapids]
        feat_marks += [(r + r0, f) for r, f in p.feat_marks]
        layer_marks += [(r + r0, li + int(n_layers[k])) for r, li in p.layer_marks]
        layers += p.layers
        mcodes += p.mcodes
        comments.update(p.comments)
        types_marks += [(r + r0, j + n_feats, names, ln + int(lines[k]))
                        for r, j, names, ln in p.types_marks]
        n_feats += len(p.feat_marks)
    for r, pos in resets.items():   # a G92 (U) before a run's first move: the axes it left
        if r > 0 and any(_is_unset(np.array(pos))):   # as they were are where the last row ended
            resets[r] = tuple(np.where(_is_unset(np.array(pos)), ends[r - 1], pos).tolist())
    fw = [(r + int(rows[k]), s) for k, p in enumerate(pieces) for r, s in p.fw_retracts]
    return _Raw(ends, es, feeds, line_no, dwells, resets, rapids, feat_marks, layer_marks, layers,
                mcodes, comments, sum(p.unknown for p in pieces), int(lines[-1]), pieces[-1].state,
                types_marks, fw)


_MOVES = frozenset(("G1", "G0", "g1", "g0"))


def _numbers_short(parts: list[str]) -> bool:
    """No number in the words ``parts`` is longer than ``MAX_NUMBER_CHARS``."""
    return all(len(v) <= MAX_NUMBER_CHARS for w in parts for v in w[1:].split(":"))


def _expand(marks: list[tuple[int, int]], m: int) -> np.ndarray:
    """Change points ``[(first row, value)]`` -> ``(m,) int`` (-1 before the first mark)."""
    out = np.full(m, -1, dtype=np.int64)
    if not marks or m == 0:
        return out
    rows = np.array([r for r, _ in marks], dtype=np.int64)
    vals = np.array([v for _, v in marks], dtype=np.int64)
    rows = np.minimum(rows, m)
    bounds = np.append(rows, m)
    counts = np.diff(bounds)
    keep = counts > 0
    first = rows[0]
    out[first:] = np.repeat(vals[keep], counts[keep])
    return out


# ----------------------------------------------------------------------------- chunks
#: the longest line a program may have: a longer one is refused before it is held whole
MAX_LINE_CHARS = 1 << 20
#: a chunk of :func:`iter_chunks` ends at the first ``;LAYER_CHANGE`` after this many bytes
CHUNK_BYTES = 8 << 20
#: ... or at the first line end after this many (the layer goes on in the next chunk)
CHUNK_MAX_BYTES = 32 << 20
_LAYER_MARK = b"\n;LAYER_CHANGE"


def _too_long(line: int) -> GcodeError:
    return GcodeError(f"line longer than {MAX_LINE_CHARS} characters (not a G-code program?)", line)


def chunk_ranges(path: Path, chunk_bytes: int):
    """Byte ranges ``(start, end, first line)`` of a program file, each ending at a line end:
    cut at the first ``;LAYER_CHANGE`` after ``chunk_bytes`` bytes (at any line end after
    ``CHUNK_MAX_BYTES``). Reads the file once, a chunk at a time; a line longer than
    ``MAX_LINE_CHARS`` is refused (naming it) before more than ``CHUNK_MAX_BYTES +
    MAX_LINE_CHARS`` is held."""
    hard = max(CHUNK_MAX_BYTES, chunk_bytes)
    need = hard + MAX_LINE_CHARS + 1
    step = max(chunk_bytes, 1 << 16)
    with open(path, "rb") as fh:
        start, line, buf, eof = 0, 1, b"", False     # buf: the file from byte `start` on
        while True:
            while True:
                k = buf.find(_LAYER_MARK, max(chunk_bytes - 1, 0), hard + len(_LAYER_MARK))
                if k >= 0:
                    cut = k + 1
                    break
                if eof or len(buf) >= need:
                    cut = None
                    if eof and len(buf) <= hard:
                        cut = len(buf)
                    else:
                        nl = buf.find(b"\n", hard - 1, need)
                        if nl >= 0:
                            cut = nl + 1
                        elif eof and len(buf) < need:
                            cut = len(buf)
                    break
                got = fh.read(min(step, need - len(buf)))
                eof = not got
                buf += got
            if cut == 0:
                return
            piece = buf if cut is None else buf[:cut]
            _check_line_lengths(piece, line)
            if cut is None:     # no line end within MAX_LINE_CHARS past the hard limit
                raise _too_long(line + piece.count(b"\n"))
            yield start, start + cut, line
            line += piece.count(b"\n")
            start, buf = start + cut, buf[cut:]


def _check_file(path: Path) -> None:
    """Refuse a file that is no G-code (its first 64 KiB) or has a line longer than
    ``MAX_LINE_CHARS``, before any of it is held whole."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16).decode("utf-8", errors="replace")
    except OSError as err:
        raise GcodeError(f"cannot read program {path}: {err.strerror or err}") from None
    _header(str(path), head)
    for _ in chunk_ranges(path, CHUNK_BYTES):
        pass


def _check_line_lengths(piece: bytes, line: int) -> None:
    """Refuse ``piece`` (bytes from line ``line`` on) when one of its lines is too long."""
    if len(piece) <= MAX_LINE_CHARS:
        return
    ends = np.flatnonzero(np.frombuffer(piece, np.uint8) == 10)
    tail = [] if piece.endswith(b"\n") else [len(piece)]
    long_ = np.flatnonzero(np.diff(np.concatenate([[-1], ends, tail])) - 1 > MAX_LINE_CHARS)
    if len(long_):
        raise _too_long(line + int(long_[0]))


def _scan_chunk(path: Path, start: int, end: int, line: int, n: int, state) -> _Raw | None:
    """Scan the lines of one byte range of ``path`` (its first is line ``line``) from
    ``state``. From ``_UNKNOWN`` (position and feed not known yet) it returns None when the
    chunk needs the true state: a line that changes a mode (``G91``, ``M82``, ``G20``), a
    G92/G28 that leaves an axis unknown, or a malformed line (the scan from the true state
    then names it). Line numbers in the result count from the chunk's first line."""
    gc_was = gc.isenabled()
    gc.disable()
    try:
        with open(path, "rb") as fh:
            fh.seek(start)
            text = fh.read(end - start).decode("utf-8", errors="replace")
        if text.endswith("\n"):
            text = text[:-1]
        unknown = state is _UNKNOWN
        if unknown and _STATEFUL.search("\n" + text):
            return None
        try:
            raw = _scan(iter(text.split("\n")), n, state)
        except GcodeError as err:
            if unknown:
                return None
            msg = str(err)
            if err.line is None:
                raise
            raise GcodeError(msg.partition(": ")[2], err.line + line - 1) from None
        if unknown and any(any(math.isnan(v) for v in pos) for pos in raw.resets.values()):
            return None
        return raw
    finally:
        if gc_was:
            gc.enable()


def _scan_job(args) -> _Raw | None:
    """:func:`_scan_chunk` of ``(path, start, end, line, n)`` from an unknown state (a worker)."""
    path, start, end, line, n = args
    return _scan_chunk(path, start, end, line, n, _UNKNOWN)


def _end_state(before: _State, raw: _Raw) -> _State:
    """The state a chunk scanned from ``_UNKNOWN`` ended in, its unknowns taken from ``before``."""
    st = raw.state
    known = np.array(st[:5], float)
    vals = np.where(_is_unset(known), np.array(before[:5], float), known).tolist()
    return _State(*vals, *st[5:])


def _scanned_ahead(ranges, path: str, n: int, pool, window: int):
    """``((start, end, line), raw)`` per range in order, each scanned by :func:`_scan_job` in
    ``pool``, at most ``window`` ranges ahead of the one handed on."""
    pending: list = []
    for r in ranges:
        pending.append((r, pool.apply_async(_scan_job, ((path, *r, n),))))
        if len(pending) > window:
            r0, res = pending.pop(0)
            yield r0, res.get()
    for r0, res in pending:
        yield r0, res.get()


@dataclass
class _Carry:
    """What passes from one chunk to the next besides the reader's state."""

    rows: int = 0                # move rows before
    layers: int = 0              # layers before
    last_layer: list | None = None
    feature: int = -1            # the ;TYPE: in force
    types: tuple | None = None   # the ;TYPES: in force (names, line), until the next ;TYPE:
    position: tuple = (0.0, 0.0, 0.0, 0.0)
    mcodes: list = field(default_factory=list)

    def _carry_types(self, raw: _Raw, seeded: bool) -> None:
        """The ;TYPES: still in force at the end of chunk ``raw`` (None once a ;TYPE: ends it)."""
        last = raw.types_marks[-1] if raw.types_marks else None
        if last is not None and last[1] >= len(raw.feat_marks):
            self.types = (last[2], last[3])
        elif len(raw.feat_marks) > int(seeded):
            self.types = None

    def program(self, rd: "ChunkReader", raw: _Raw, line: int) -> Program:
        """The chunk ``raw`` (line numbers from its first line ``line``) as a :class:`Program`."""
        cont = self.last_layer is not None and not (raw.layer_marks and raw.layer_marks[0][0] == 0)
        if cont:   # rows before the chunk's first layer mark belong to the layer still open
            raw.layers.insert(0, list(self.last_layer))
            raw.layer_marks = [(0, 0)] + [(r, li + 1) for r, li in raw.layer_marks]
        seeded = self.feature >= 0
        if seeded:   # the ;TYPE: in force opens the chunk (the ;TYPES: marks' next one moves on)
            raw.feat_marks = [(0, self.feature)] + list(raw.feat_marks)
            raw.types_marks = [(r, j + 1, names, ln) for r, j, names, ln in raw.types_marks]
            if self.types is not None:
                raw.types_marks.insert(0, (0, 1, *self.types))
        self._carry_types(raw, seeded)
        self.mcodes += raw.mcodes
        raw.mcodes, raw.comments = list(self.mcodes), rd.comments
        prog = _assemble(rd.name, rd.keys, [raw])
        mv = prog.moves
        mv.line[:] += line - 1
        if len(mv) and 0 not in raw.resets:
            mv.start[0] = self.position
        first = self.layers - 1 if cont else self.layers
        prog = replace(prog, first_layer=first, first_row=self.rows)
        self.rows += len(mv)
        self.layers = first + len(prog.layers)
        if prog.layers:
            self.last_layer = list(prog.layers[-1])
        if raw.feat_marks:
            self.feature = raw.feat_marks[-1][1]
        self.position = tuple(raw.state[:4])
        return prog


class ChunkReader:
    """A program file as consecutive :class:`Program` chunks (runs of layers, see
    :func:`chunk_ranges`), each holding its own rows only: the chunked form of
    :func:`read_program`, with the same rows, lines, layers and features. A chunk's layers are
    its own (``Moves.layer`` indexes them); ``first_layer``/``first_row`` place them in the
    whole program (a layer cut by ``CHUNK_MAX_BYTES`` appears in both chunks).

    ``header`` and ``comments`` come from the file's first and last 64 KiB (a foreign
    slicer's ``; key = value`` block is at its end); a chunk's ``machine_limits`` are those the
    M-codes up to its end set. With a ``multiprocessing`` pool, :meth:`chunks` has the chunks
    scanned in its processes from an unknown position (:func:`_scan_job`), filled in here from
    where the chunk before ended; a chunk that needs the true state is scanned here.
    """

    def __init__(self, source: str | Path, chunk_bytes: int | None = None):
        p = Path(source)
        self.path, self.name, self.chunk_bytes = p, str(p), chunk_bytes or CHUNK_BYTES
        try:
            size = p.stat().st_size
            with open(p, "rb") as fh:
                head = fh.read(1 << 16).decode("utf-8", errors="replace")
                fh.seek(max(size - (1 << 16), 0))
                tail = fh.read(1 << 16).decode("utf-8", errors="replace")
        except OSError as err:
            raise GcodeError(f"cannot read program {p}: {err.strerror or err}") from None
        self.keys, self.n = _header(self.name, head)
        comments: dict = {}
        for part in (head, tail):
            for raw in part.split("\n"):
                if raw.startswith("; ") and " = " in raw and not raw.startswith(HEADER_PREFIX):
                    k, _, v = raw[2:].partition(" = ")
                    comments[k.strip()] = v.strip()
        self.comments = comments
        self.header = _ends_with_end_line(_make_header(self.keys, comments), tail)

    def chunks(self, pool=None, window: int = 2):
        """Yield the chunks (:class:`Program`) in file order."""
        ranges = chunk_ranges(self.path, self.chunk_bytes)
        pairs = ((r, None) for r in ranges) if pool is None else \
            _scanned_ahead(ranges, str(self.path), self.n, pool, window)
        state, carry = _START, _Carry()
        gc_was = gc.isenabled()
        for (s, e, ln), raw in pairs:
            usable = raw is not None and state[5] and not state[6] and not state[8]
            if not usable:
                raw = _scan_chunk(self.path, s, e, ln, self.n, state)
            else:
                end = _end_state(state, raw)
                raw = _join([_Raw(state=state), raw])
                raw.state = end
            gc.disable()
            try:
                prog = carry.program(self, raw, ln)
            finally:
                if gc_was:
                    gc.enable()
            state = raw.state
            yield prog
