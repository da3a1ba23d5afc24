"""The viewer: PNG layer / contact sheet / per-layer PNGs, the HTML viewer (also in a real
headless browser when Debian's chromium is installed) and `mnslice view`."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mnslice.features import Feature

from _paths import MODELS
from mnslice.analysis.moves import LayerIndex, travel_mask
from mnslice.analysis.timing import naive_move_times
from mnslice.errors import MnsliceError
from mnslice.view import data as vd
from mnslice.view import png as vp
from mnslice.view.data import build_view_data
from mnslice.view.html import write_html

SOLID = int(Feature.SOLID_INFILL)
EXT = int(Feature.EXTERNAL_PERIMETER)

def contract_header(offsets: str, platform_radius: float, source: str) -> str:
    """The contract header of a 2-nozzle program (0.4 mm nozzles, 0.45 x 0.2 mm beads), G90, M83."""
    keys = {"contract": 1, "nozzles": 2, "offsets": offsets, "nozzle_diameters": "0.4 0.4",
            "filament_diameter": 1.75, "line_width": 0.45, "layer_height": 0.2,
            "first_layer_height": 0.2, "platform_radius": platform_radius,
            "travel_limits": "-150,150 -150,150", "transform": "1 0 0 0 0 1 0 0 0 0 1 0",
            "source": source}
    return "".join(f"; mnslice:{k} = {v}\n" for k, v in keys.items()) + "G90\nM83\n"


def _layer(index: int, z: float) -> list[str]:
    return [";LAYER_CHANGE", f";Z:{z:g}", ";HEIGHT:0.2", f";LAYER:{index}"]


def dataset_program() -> str:
    """Two layers, two nozzles 40 mm apart along X, U = 0 while depositing, F1800 throughout.

    Layer 0: solid raster, nozzle 1 over x in [-40, -20], y in [-10, 10] (nozzle 2 over
    x in [0, 20]), then a U-only travel 0 -> 90 deg. Layer 1: one perimeter square per nozzle.
    """
    e = "E{0:g}:{0:g}".format
    lines = contract_header("0,0 40,0", 150, "test.stl").splitlines() + _layer(0, 0.2) + ["G0 X-40 Y-10 Z0.2 U0 F1800", ";TYPE:Solid infill"]
    ys = np.arange(-10, 10.001, 0.45)
    for j, y in enumerate(ys):
        lines.append(f"G1 X{-20 if j % 2 == 0 else -40} Y{y:.3f} {e(0.5)}")
        if j + 1 < len(ys):
            lines.append(f"G1 Y{ys[j + 1]:.3f} {e(0.01)}")
    lines += [";TYPE:Custom", f"G1 {e(-0.5)}", "G0 X-30 Y0", "G0 U90", f"G1 {e(0.5)}"]
    lines += _layer(1, 0.4) + ["G0 X-30 Y-10 Z0.4 U0", ";TYPE:External perimeter"]
    lines += [f"G1 X{x} Y{y} {e(0.5)}" for x, y in ((-20, -10), (-20, 10), (-30, 10), (-30, -10))]
    lines += [";TYPE:Custom", f"G1 {e(-0.5)}"]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def dataset():
    """``(header, moves, deposits)`` of :func:`dataset_program` read back and simulated."""
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import simulate

    prog = read_program("dataset.gcode", text=dataset_program())
    sim = simulate(prog, times=np.ones(len(prog.moves)))
    assert not sim.violations and sim.deposits.nozzle.tolist().count(1) > 40
    return prog.header, prog.moves, sim.deposits


def _color_mask(img: np.ndarray, hex_color: str, tol: float = 0.08) -> np.ndarray:
    c = np.array([int(hex_color[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    return np.all(np.abs(img[..., :3] - c) < tol, axis=-1)


# ----------------------------------------------------------------------------- helpers
def test_layer_index_and_check(dataset):
    header, moves, deps = dataset
    idx = LayerIndex(moves, deps)
    assert idx.layers.tolist() == [0, 1]
    assert idx.z(0) == pytest.approx(0.2) and idx.z(1) == pytest.approx(0.4)
    assert np.all(moves.layer[idx.move_rows(1)] == 1)
    with pytest.raises(MnsliceError, match=r"^layer 99 out of range \(program has 2 layers\)$"):
        idx.check(99)
    assert vd.default_head_move(idx, 0) == 1  # first depositing move


def test_travel_of_rotating_move_is_an_arc(dataset):
    header, moves, _ = dataset
    u_only = int(np.flatnonzero((moves.end[:, 3] - moves.start[:, 3]) == 90)[0])
    assert travel_mask(moves)[u_only]
    (path,) = vd.nozzle1_paths(moves, [u_only])
    assert len(path) >= 46  # sampled every 2 degrees
    np.testing.assert_allclose(np.linalg.norm(path, axis=1), 30.0, atol=1e-9)
    np.testing.assert_allclose(path[0], [-30, 0], atol=1e-9)
    np.testing.assert_allclose(path[-1], [0, 30], atol=1e-9)  # R(-90)(-30, 0)


def test_head_points_use_frames(dataset):
    header, moves, _ = dataset
    row = int(np.flatnonzero(moves.layer == 1)[0])  # the layer-change move: start (-30, 0) at U = 90
    h = vd.head_points(header, moves, row)
    np.testing.assert_allclose(h, [[0, 30], [0, -10]], atol=1e-9)  # R(-90)((-30,0)+o_k)


def test_naive_times(dataset):
    _, moves, _ = dataset
    t = naive_move_times(moves)
    assert t[1] == pytest.approx(20 / 30.0)  # 20 mm at 1800 mm/min
    u_only = int(np.flatnonzero((moves.end[:, 3] - moves.start[:, 3]) == 90)[0])
    assert t[u_only] == pytest.approx(90 / 30.0)  # degrees / (deg/s)
    lt = vd.layer_times_from(moves, t)
    assert set(lt) == {0, 1} and lt[1] == pytest.approx(t[moves.layer == 1].sum())


# ----------------------------------------------------------------------------- PNG
def test_render_layer_pixels_where_deposits_are(dataset, tmp_path):
    from matplotlib.image import imread

    header, moves, deps = dataset
    kw = dict(figsize=(8.0, 7.0), dpi=100, extent="part", title_extra="test")
    out = vp.render_layer(header, moves, deps, 0, tmp_path / "l0.png", layer_time_s=83.0, **kw)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = imread(out)
    assert img.shape[:2] == (700, 800)
    fig = vp.layer_figure(header, moves, deps, 0, layer_time_s=83.0, **kw)
    fig.canvas.draw()
    ax = fig.axes[0]
    assert "layer 0" in ax.get_title() and "Z = 0.200" in ax.get_title() and "1 min 23 s" in ax.get_title()
    assert [t.get_text() for t in ax.get_legend().get_texts()][:2] == ["nozzle 1", "nozzle 2"]
    H = img.shape[0]
    centroids = []
    for k, expect in enumerate([(-30.0, 0.0), (10.0, 0.0)]):
        mask = _color_mask(img, vd.nozzle_color(k))
        assert mask.sum() > 2000, f"nozzle {k + 1}: only {mask.sum()} pixels of its colour"
        r, c = np.nonzero(mask)
        cx, cy = c.mean(), r.mean()
        ex, ey = ax.transData.transform(expect)
        assert abs(cx - ex) < 12 and abs(cy - (H - ey)) < 12, (k, (cx, cy), (ex, H - ey))
        # the colour stays inside that nozzle's band (plus the head dot of 3 px)
        xs = ax.transData.inverted().transform(np.column_stack([c, H - r]))[:, 0]
        assert np.quantile(xs, 0.99) < expect[0] + 11 and np.quantile(xs, 0.01) > expect[0] - 11
        centroids.append(cx)
    px_per_mm = (ax.transData.transform((1, 0)) - ax.transData.transform((0, 0)))[0]
    assert centroids[1] - centroids[0] == pytest.approx(40 * px_per_mm, rel=0.05)  # nozzle 2 to the right
    grey = _color_mask(img, vd.TRAVEL_COLOR, tol=0.12)  # travel drawn (faint)
    assert grey.sum() > 0


@pytest.fixture(scope="module")
def sliced():
    """``(header, moves, deposits)`` of the 25 mm square sliced with linear2 (no skirt), read back."""
    from mnslice.config import load_config
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import simulate
    from mnslice.pipeline import slice_to_text

    cfg = load_config("linear2", {"print": {"layer_height": 0.4, "first_layer_height": 0.4,
                                            "skirt_loops": 0}})
    text, _, _ = slice_to_text(MODELS / "square_25.stl", cfg, jobs=2)
    prog = read_program("square_25.gcode", text=text)
    sim = simulate(prog)
    assert not sim.violations
    return prog.header, prog.moves, sim.deposits


def test_render_sliced_layer_pixels_on_the_part(sliced, tmp_path):
    """Layer 0 of a real program (solid bottom): both nozzles' colours fill the square, none outside."""
    from matplotlib.image import imread

    header, moves, deps = sliced
    kw = dict(figsize=(6.0, 6.0), dpi=100, extent="part", travel=False)
    img = imread(vp.render_layer(header, moves, deps, 0, tmp_path / "l0.png", **kw))
    fig = vp.layer_figure(header, moves, deps, 0, **kw)
    fig.canvas.draw()
    ax, (H, W) = fig.axes[0], img.shape[:2]
    ys, xs = np.mgrid[0:H, 0:W]
    part_xy = ax.transData.inverted().transform(np.column_stack([xs.ravel(), H - ys.ravel()])).reshape(H, W, 2)
    (x0, y0), (x1, y1) = ax.bbox.get_points()
    in_axes = (xs >= x0) & (xs <= x1) & (H - ys >= y0) & (H - ys <= y1)   # not the legend
    heads = vd.head_points(header, moves, vd.default_head_move(LayerIndex(moves, deps), 0))
    near_head = np.min(np.linalg.norm(part_xy[:, :, None, :] - heads, axis=-1), axis=-1) < 1.5
    masks = [_color_mask(img, vd.nozzle_color(k)) & in_axes & ~near_head for k in range(2)]
    for k, mask in enumerate(masks):
        xy = part_xy[mask]
        assert len(xy) > 500, f"nozzle {k + 1}: only {len(xy)} pixels of its colour"
        assert np.abs(xy).max() < 12.5 + 0.5, f"nozzle {k + 1} drawn outside the 25 mm square"
    inner = np.all(np.abs(part_xy) < 11.0, axis=-1)
    # a solid layer: the tracks fill the square (beads drawn 90 % of their width, less antialiased edges; the rest light gaps between
    # tracks), each nozzle a good share of it
    assert (masks[0] | masks[1])[inner].mean() > 0.6
    assert min(m[inner].mean() for m in masks) > 0.2


def test_html_of_a_sliced_program(sliced):
    header, moves, deps = sliced
    data = build_view_data(header, moves, deps)
    assert [L["i"] for L in data["layers"]] == sorted(set(moves.layer[moves.layer >= 0].tolist()))
    assert data["nozzles"] == 2 and len(data["layers"]) == 25
    for k in range(2):
        c = np.array(data["layers"][0]["n"][k]["c"]).reshape(-1, 2) / data["scale"]
        assert len(c) > 20 and np.abs(c).max() <= 12.5


def test_render_layer_rejects_bad_input(dataset, tmp_path):
    header, moves, deps = dataset
    with pytest.raises(MnsliceError, match="out of range"):
        vp.render_layer(header, moves, deps, 5, tmp_path / "x.png")
    with pytest.raises(MnsliceError, match="move 10000 out of range"):
        vp.render_layer(header, moves, deps, 0, tmp_path / "x.png", head_at=10000)
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_contact_sheet_and_all_layers(dataset, tmp_path):
    from matplotlib.image import imread

    header, moves, deps = dataset
    sheet = vp.render_contact_sheet(header, moves, deps, tmp_path / "sheet.png", dpi=80)
    img = imread(sheet)
    assert img.shape[0] > 100 and img.shape[1] > 300
    for k in range(2):
        assert _color_mask(img, vd.nozzle_color(k)).sum() > 50
    paths = vp.render_all_layers(header, moves, deps, tmp_path / "layers", dpi=50, figsize=(6, 5))
    assert [p.name for p in paths] == ["layer_0000.png", "layer_0001.png"]
    assert all(imread(p).shape[:2] == (250, 300) for p in paths)
    assert sorted(x.name for x in (tmp_path / "layers").iterdir()) == ["layer_0000.png", "layer_0001.png"]
    assert vd.pick_layers(np.arange(100), 5) == [0, 25, 50, 74, 99]


def test_preview_layer_prefers_infill(dataset):
    _, moves, deps = dataset
    assert vd.preview_layer(LayerIndex(moves, deps)) == 0  # layer 1 has only a perimeter


# ----------------------------------------------------------------------------- HTML
def test_html_self_contained_and_deterministic(dataset, tmp_path):
    header, moves, deps = dataset
    p1 = write_html(header, moves, deps, tmp_path / "a.html", feature_times={"Solid infill": 30.0,
                                                                            "External perimeter": 10.0})
    p2 = write_html(header, moves, deps, tmp_path / "b.html", feature_times={"Solid infill": 30.0,
                                                                            "External perimeter": 10.0})
    text = p1.read_text()
    assert p1.read_bytes() == p2.read_bytes()
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text.lower()
    m = re.search(r'<script id="mnslice-data" type="application/json">(.*?)</script>', text, re.S)
    data = json.loads(m.group(1))
    assert [L["i"] for L in data["layers"]] == [0, 1]
    assert data["nozzles"] == 2 and data["scale"] == 100
    L0 = data["layers"][0]
    for k, x_range in enumerate([(-40, -20), (0, 20)]):
        c = np.array(L0["n"][k]["c"]).reshape(-1, 2) / 100.0
        assert c[:, 0].min() == pytest.approx(x_range[0]) and c[:, 0].max() == pytest.approx(x_range[1])
        assert len(L0["n"][k]["s"]) == len(L0["n"][k]["f"]) == len(L0["n"][k]["k"])
    assert data["feature_times"][SOLID] == 30.0
    # travel includes the rotating move sampled as an arc of radius 30
    tr = np.array(L0["tr"]["c"]).reshape(-1, 2) / 100.0
    assert np.sum(np.abs(np.linalg.norm(tr, axis=1) - 30) < 0.02) >= 40
    assert L0["key"]["u"][-1] == 9000 and len(L0["key"]["t"]) == np.sum(moves.layer == 0) + 1


def test_html_thins_large_programs(dataset):
    header, moves, deps = dataset
    data = build_view_data(header, moves, deps, max_vertices=50)
    assert "every" in data["note"] and [L["i"] for L in data["layers"]][-1] == 1


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _run_chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    exe = _chromium()
    base = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--window-size=1200,900",
            "--virtual-time-budget=3000"]
    return subprocess.run(base + args, capture_output=True, text=True, timeout=60)


@pytest.mark.skipif(_chromium() is None, reason="no chromium (apt-get install chromium)")
def test_html_in_headless_browser(dataset, tmp_path):
    from matplotlib.image import imread

    header, moves, deps = dataset
    page = write_html(header, moves, deps, tmp_path / "v.html")
    url = page.resolve().as_uri()
    for i, frag in enumerate(["", "#layer=0&t=20&machine=1&color=feature"]):
        dom = _run_chromium(["--dump-dom", url + frag], tmp_path / f"prof{i}")
        head = dom.stdout[:400]
        assert 'data-status="ok"' in head, (head, dom.stderr[-2000:])
    shot = tmp_path / "shot.png"
    r = _run_chromium([f"--screenshot={shot}", url], tmp_path / "prof-shot")
    assert shot.exists(), r.stderr[-2000:]
    img = imread(shot)
    assert img.shape[:2] == (900, 1200)
    canvas = img[:, 320:]  # right of the sidebar
    for k in range(2):
        n = _color_mask(canvas, vd.nozzle_color(k), tol=0.1).sum()
        assert n > 500, f"nozzle {k + 1}: {n} pixels in the browser screenshot"
    # nozzle 2's pixels lie to the right of nozzle 1's (40 mm offset, part frame)
    c1 = np.nonzero(_color_mask(canvas, vd.nozzle_color(0), tol=0.1))[1].mean()
    c2 = np.nonzero(_color_mask(canvas, vd.nozzle_color(1), tol=0.1))[1].mean()
    assert c2 > c1 + 100


# ----------------------------------------------------------------------------- CLI
PROGRAM = contract_header("0,0 20,0", 60, "hand.stl") + """\
;LAYER_CHANGE
;Z:0.2
;HEIGHT:0.2
;LAYER:0
G0 Z0.2 F600
G0 X-30 Y-10 U0 F6000
;TYPE:External perimeter
G1 X-10 Y-10 E0.7:0.7 F1800
G1 X-10 Y10 E0.7:0.7
G1 X-30 Y10 E0.7:0.7
G1 X-30 Y-10 E0.7:0.7
G1 E-0.5:-0.5
G0 X-28 Y-8 F6000
G1 E0.5:0.5
;TYPE:Solid infill
G1 X-12 Y-8 E0.5:0.5 F2400
G1 X-12 Y-7.55 E0.01:0.01
G1 X-28 Y-7.55 E0.5:0.5
G1 E-0.5:-0.5
G0 X-30 Y0 F6000
G0 U90 F7200
G1 E0.5:0.5
;TYPE:Perimeter
G1 X-30 Y0 U180 E1.5:0 F1800
G1 E-0.5:-0.5
;LAYER_CHANGE
;Z:0.4
;HEIGHT:0.2
;LAYER:1
G0 Z0.4 U0 F600
G0 X-30 Y-10 F6000
G1 E0.5:0.5
;TYPE:External perimeter
G1 X-10 Y-10 E0.7:0.7 F1800
G1 X-10 Y10 E0.7:0.7
G1 X-30 Y10 E0.7:0.7
G1 X-30 Y-10 E0.7:0.7
G1 E-0.5:-0.5
"""


@pytest.fixture()
def program_file(tmp_path):
    pytest.importorskip("mnslice.gcode.reader", reason="gcode/reader.py not written yet")
    pytest.importorskip("mnslice.analysis.simulate", reason="analysis/simulate.py not written yet")
    p = tmp_path / "hand.gcode"
    p.write_text(PROGRAM)
    return p


def test_cli_bad_layer_is_one_line_exit_2(program_file, tmp_path, capsys):
    from mnslice.cli import main

    rc = main(["view", str(program_file), "--layer", "99", "--png", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err == "error: layer 99 out of range (program has 2 layers)\n"
    assert not (tmp_path / "x.png").exists()
    assert main(["view", str(tmp_path / "missing.gcode")]) == 2
    assert main(["view", str(program_file), "--layers", "0-x", "--png", str(tmp_path / "s.png")]) == 2
    assert main(["view", str(program_file), "--head-at", "100000", "--png", str(tmp_path / "s.png")]) == 2


def test_cli_outputs(program_file, tmp_path, capsys):
    from matplotlib.image import imread

    from mnslice.cli import main

    png, html, sheet, d = tmp_path / "l.png", tmp_path / "v.html", tmp_path / "sheet.png", tmp_path / "d"
    assert main(["view", str(program_file), "--layer", "0", "--png", str(png), "--html", str(html)]) == 0
    img = imread(png)
    assert _color_mask(img, vd.nozzle_color(0)).sum() > 100 and _color_mask(img, vd.nozzle_color(1)).sum() > 100
    assert 'id="mnslice-data"' in html.read_text()
    assert main(["view", str(program_file), "--layers", "all", "--png", str(sheet)]) == 0
    assert sheet.exists()
    assert main(["view", str(program_file), "--layers", "all", "--out-dir", str(d)]) == 0
    assert sorted(p.name for p in d.iterdir()) == ["layer_0000.png", "layer_0001.png"]
    # --head-at LINE picks that move's layer; default output is PROGRAM.html
    assert main(["view", str(program_file), "--head-at", "36", "--png", str(tmp_path / "h.png")]) == 0
    assert main(["view", str(program_file)]) == 0
    assert program_file.with_suffix(".html").exists()
    assert not [p for p in tmp_path.rglob("*.tmp")]


def test_preview_for_program(program_file, tmp_path):
    out = vp.preview_for_program(program_file, tmp_path / "p.png")
    assert out.exists() and out.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("asset", ["viewer.js", "viewer.css"])
def test_page_inlines_its_package_data_assets(dataset, tmp_path, asset):
    """The page's script and style are package data files, inlined whole into the page."""
    from importlib.resources import files

    header, moves, deps = dataset
    text = write_html(header, moves, deps, tmp_path / "v.html").read_text()
    body = files("mnslice.view").joinpath("assets", asset).read_text(encoding="utf-8")
    assert len(body) > 500 and body in text
    assert not re.search(r"__(STYLE|SCRIPT|DATA|TITLE)__", text)


def _plate_program() -> str:
    """Contract 2, two nozzles 40 mm apart with their materials, a plate of two parts at
    x = -30 and x = +30 (nozzle 1 lays a 10 mm square ring around each)."""
    head = contract_header("0,0 40,0", 150, "plate").replace("contract = 1", "contract = 2")
    head = "".join(ln for ln in head.splitlines(True) if "transform" not in ln and "source" not in ln)
    head = head.replace("G90\n", "; mnslice:materials = PLA TPU\n; mnslice:parts = 2\n"
                        "; mnslice:part = 1 a.stl 1 0 0 -30 0 1 0 0 0 0 1 0\n"
                        "; mnslice:part = 2 b.stl 1 0 0 30 0 1 0 0 0 0 1 0\nG90\n")
    lines = head.splitlines() + _layer(0, 0.2) + ["G0 X-35 Y-5 Z0.2 U0 F1800", ";TYPE:External perimeter"]
    for cx in (-30, 30):
        lines += [f"G0 X{cx - 5} Y-5"]
        lines += [f"G1 X{x} Y{y} E0.5:0" for x, y in ((cx + 5, -5), (cx + 5, 5), (cx - 5, 5), (cx - 5, -5))]
    return "\n".join(lines + ["; mnslice:end"]) + "\n"


def test_views_fit_the_part_or_the_platform(program_file, tmp_path, capsys):
    """`--fit part` (default) zooms to the beads, `--fit platform` shows the whole platform;
    the page carries its fit; a bad value is one line, exit 2."""
    from mnslice.cli import main
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import simulate

    prog = read_program("plate.gcode", text=_plate_program())     # platform radius 150
    sim = simulate(prog, times=np.ones(len(prog.moves)))
    spans = {}
    for fit in ("part", "platform"):
        fig = vp.layer_figure(prog.header, prog.moves, sim.deposits, 0, extent=fit)
        x0, x1 = fig.axes[0].get_xlim()
        spans[fit] = x1 - x0
    R = float(prog.header.platform_radius)
    assert spans["platform"] >= 2 * R > 2 * spans["part"]
    for fit in ("part", "platform"):
        page = tmp_path / f"{fit}.html"
        assert main(["view", str(program_file), "--html", str(page), "--fit", fit]) == 0
        data = json.loads(re.search(r'id="mnslice-data" type="application/json">(.*?)</script>',
                                    page.read_text(), re.S).group(1))
        assert data["fit"] == fit
    capsys.readouterr()
    bad = tmp_path / "bad.png"
    assert main(["view", str(program_file), "--png", str(bad), "--fit", "sideways"]) == 2
    assert capsys.readouterr().err == "error: --fit must be part or platform, not 'sideways'\n"
    assert not bad.exists()


def test_page_shows_materials_and_each_plate_part(tmp_path):
    """Contract 2's materials label the nozzles (page and PNG legend); a plate's parts get an
    outline each on the page, around that part's beads only."""
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import simulate

    prog = read_program("plate.gcode", text=_plate_program())
    sim = simulate(prog, times=np.ones(len(prog.moves)))
    data = build_view_data(prog.header, prog.moves, sim.deposits)
    assert data["labels"] == ["nozzle 1 (PLA)", "nozzle 2 (TPU)"]
    outlines = data["layers"][0]["po"]
    assert len(outlines) == 2
    for ring, cx in zip(outlines, (-30, 30)):
        xy = np.asarray(ring, float).reshape(-1, 2) / data["scale"]
        assert np.allclose(xy[:, 0].min(), cx - 5, atol=0.01) and np.allclose(xy[:, 0].max(), cx + 5, atol=0.01)
        assert np.allclose(np.abs(xy[:, 1]).max(), 5, atol=0.01)
    fig = vp.layer_figure(prog.header, prog.moves, sim.deposits, 0)
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert texts[:2] == ["nozzle 1 (PLA)", "nozzle 2 (TPU)"]
    from dataclasses import replace

    one = build_view_data(replace(prog.header, parts=()), prog.moves, sim.deposits)
    assert one["layers"][0]["po"] == []


def test_page_merges_straight_runs_and_says_so():
    """A serpentine of 1 mm moves along straight lines: the page draws each line with its two
    ends (within DRAW_TOL of every original point), keeps one head key per straight run of at
    most KEY_RUN moves, and its note says how many points it drew."""
    import shapely

    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import simulate

    head = contract_header("0,0 40,0", 150, "serp.stl")
    lines = head.splitlines() + _layer(0, 0.2) + ["G0 X-20 Y-10 Z0.2 U0 F1800", ";TYPE:Solid infill"]
    ys = np.arange(-10, 10.001, 0.45)
    for j, y in enumerate(ys):
        xs = np.arange(-20, 0.001, 1.0) if j % 2 == 0 else np.arange(0, -20.001, -1.0)
        lines += [f"G0 X{xs[0]:g} Y{y:.3f}"] + [f"G1 X{x:g} Y{y:.3f} E0.03:0.03" for x in xs[1:]]
    prog = read_program("serp.gcode", text="\n".join(lines) + "\n")
    sim = simulate(prog, times=np.ones(len(prog.moves)))
    data = build_view_data(prog.header, prog.moves, sim.deposits)
    L = data["layers"][0]
    g = L["n"][0]
    assert len(g["s"]) == len(ys)                             # one polyline per line
    assert len(g["c"]) // 2 == 2 * len(ys)                    # ... with its two ends only
    drawn = shapely.union_all([shapely.linestrings(np.asarray(g["c"][2 * a:2 * b], float).reshape(-1, 2) / 100)
                               for a, b in zip(g["s"], g["s"][1:] + [len(g["c"]) // 2])])
    pts = np.concatenate([sim.deposits.a[sim.deposits.nozzle == 0], sim.deposits.b[sim.deposits.nozzle == 0]])
    assert shapely.distance(shapely.points(pts), drawn).max() <= vd.DRAW_TOL + 1e-9
    moves = int(np.sum(prog.moves.layer == 0))
    assert len(L["key"]["t"]) < moves / 4                      # straight runs: few keys
    assert "drawn with" in data["note"] and "nothing visible left out" in data["note"]
    assert max(g["k"]) < len(L["key"]["t"])                    # polylines index the kept keys
