"""Benchmark: reading programs back at scale (issue 13), peak memory and wall time.

    .venv/bin/python benchmarks/bench_simulate.py [--sizes 5000000,20000000] [--keep DIR]
        [--skip-mesh] [--skip-view] [--label after] [--out benchmarks/results/simulate.md]

Generates 4-nozzle contract programs of the given line counts (offsets 0,0 20,0 40,0 60,0:
each nozzle fills a 20 mm band with a serpentine of 1 mm segments, the platform at U 0 and 90
in turn, a run of moves that turn U while they extrude, retract / travel / prime between runs,
``;TYPE:`` changes; the layer bodies are written once and joined, so 20 million lines take a
few seconds). Each figure is one child process under ``/usr/bin/time -v`` (wall time and peak
RSS of the child):

- ``mnslice simulate --json`` of each size (targets: peak RSS <= 1 GiB at 5 M and 20 M lines,
  wall <= 20 s at 5 M on 2 cores; time and memory linear in size);
- ``mnslice simulate --mesh`` of the counter x0.6 ``square4`` program (target <= 1.5 GiB);
- ``mnslice view --html`` of the 5 M program (target <= 1.5 GiB) and the page opened in
  headless chromium (target <= 10 s; skipped without chromium).

The machine's load (``/proc/loadavg``) is written beside each figure: it is shared. Results go
to ``--out`` as a Markdown table (one section per ``--label``; an existing section of that
label is replaced).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
GIB = 1 << 30

HEADER = """; mnslice:contract = 2
; mnslice:nozzles = 4
; mnslice:offsets = 0,0 20,0 40,0 60,0
; mnslice:nozzle_diameters = 0.4 0.4 0.4 0.4
; mnslice:filament_diameter = 1.75
; mnslice:line_width = 0.45
; mnslice:layer_height = 0.2
; mnslice:first_layer_height = 0.2
; mnslice:platform_radius = 100
; mnslice:travel_limits = -150,150 -150,150
; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0
; mnslice:source = synthetic.stl
M201 X1000 Y1000 Z200 U720 E3000
M203 X12000 Y12000 Z720 U10800 E3600
M204 P1000 T1000
M566 X480 Y480 Z24 U600 E300
G90
M83
G1 E-0.8:-0.8:-0.8:-0.8 F2100
"""
END = "M104 S0\nM84\n; mnslice:end\n"
W, H, FIL = 0.45, 0.2, 1.75
E_PER_MM = W * H / (math.pi * (FIL / 2) ** 2)


def _fmt(a) -> list[str]:
    """Numbers with three decimals (vectorised)."""
    import numpy as np

    return np.char.mod("%.3f", np.asarray(a, float)).tolist()


def layer_body(u: float, curved: bool) -> str:
    """One layer after its first travel (no Z in it): prime, serpentine bands, a curved run,
    retract. Every nozzle is active (the four bands are the same shape)."""
    import numpy as np

    lines = ["G1 E0.8:0.8:0.8:0.8 F2100"]
    seg = 1.0
    xs = -40.0 + W / 2 + W * np.arange(int(20 / W))
    ys = np.arange(-40.0, 40.0 + 1e-9, seg)
    for j, x in enumerate(xs):
        if j == 0:
            lines.append(";TYPE:Solid infill")
        elif j == len(xs) // 2:
            lines.append(";TYPE:Internal infill")
        yy = ys if j % 2 == 0 else ys[::-1]
        if j:   # the connecting step to the next line
            e = f"{W * E_PER_MM:.5f}"
            lines.append(f"G1 X{x:.3f} Y{yy[0]:.3f} E{e}:{e}:{e}:{e}")
        e = f"{seg * E_PER_MM:.5f}"
        ev = f"E{e}:{e}:{e}:{e}"
        lines += [f"G1 X{x:.3f} Y{y} {ev}" for y in _fmt(yy[1:])]
        if j == 0:
            lines[-len(yy) + 1] += " F2400"
    if curved:   # U turns while every nozzle extrudes (curves in the part frame)
        lines.append(";TYPE:Perimeter")
        x0, y0 = xs[-1], ys[0] if len(xs) % 2 == 0 else ys[-1]
        for k in range(1, 41):
            e = f"{0.5 * E_PER_MM:.5f}"
            lines.append(f"G1 X{x0:.3f} Y{y0 + (0.5 * k if y0 < 0 else -0.5 * k):.3f} "
                         f"U{u + 0.25 * k:.3f} E{e}:{e}:{e}:{e}")
    lines.append("G1 E-0.8:-0.8:-0.8:-0.8 F2100")
    return "\n".join(lines) + "\n"


def generate(path: Path, n_lines: int) -> int:
    """Write a program of about ``n_lines`` lines to ``path``; returns its line count."""
    bodies = [layer_body(0.0, True), layer_body(90.0, True)]
    counts = [b.count("\n") for b in bodies]
    count = HEADER.count("\n")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(HEADER)
        layer = 0
        while count < n_lines:
            z = H * (layer + 1)
            p = layer % 2
            u = 90.0 * p
            fh.write(f";LAYER_CHANGE\n;Z:{z:.3f}\n;HEIGHT:{H}\n;LAYER:{layer}\n"
                     f"G0 X-39.775 Y-40.000 Z{z:.3f} U{u:.3f} F7200\n")
            fh.write(bodies[p])
            count += 5 + counts[p]
            layer += 1
        fh.write(END)
    return count + END.count("\n")


def load() -> str:
    return Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"


def _tree_rss(root: int) -> int:
    """Bytes resident in process ``root`` and all its descendants (from ``/proc``)."""
    parent, rss = {}, {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            st = (d / "stat").read_text()
            fields = st[st.rindex(")") + 2:].split()
            parent[int(d.name)] = int(fields[1])
            rss[int(d.name)] = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError, IndexError):
            continue
    total, todo = 0, [root]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += [c for c, pp in parent.items() if pp == p]
    return total


def timed(cmd: list[str], stdout=subprocess.DEVNULL) -> dict:
    """Run ``cmd`` under ``/usr/bin/time -v``: wall s, CPU s, peak RSS bytes (the largest
    process, and ``tree``: all its processes together, sampled every 0.2 s), exit code, load."""
    import threading

    before = load()
    t0 = time.perf_counter()
    proc = subprocess.Popen(["/usr/bin/time", "-v", *cmd], stdout=stdout, stderr=subprocess.PIPE,
                            text=True)
    peak = [0]

    def sample():
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            time.sleep(0.2)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, err = proc.communicate()
    th.join()
    p = subprocess.CompletedProcess(cmd, proc.returncode, out, err)
    wall = time.perf_counter() - t0
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    rss = int(m.group(1)) * 1024 if m else -1
    cpu = sum(float(x) for x in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)", p.stderr))
    if p.returncode:
        print(p.stderr[-2000:], file=sys.stderr)
    return {"wall": wall, "cpu": cpu, "rss": rss, "tree": peak[0], "rc": p.returncode, "load": before,
            "stdout": p.stdout}


def mnslice(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("mnslice")
    return [str(exe) if exe.exists() else "mnslice", *args]


def chromium_open(page: Path, shot: Path) -> float | None:
    """Seconds for headless chromium to load ``page`` and take a screenshot (None: no chromium)."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        return None
    t0 = time.perf_counter()
    subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--window-size=1200,800",
                    f"--screenshot={shot}", page.as_uri()], stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, timeout=300)
    return time.perf_counter() - t0 if shot.exists() else math.inf


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="5000000,20000000")
    ap.add_argument("--keep", type=Path, default=None, help="directory for the programs (reused)")
    ap.add_argument("--skip-mesh", action="store_true")
    ap.add_argument("--skip-view", action="store_true")
    ap.add_argument("--skip-simulate", action="store_true")
    ap.add_argument("--label", default="after")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "simulate.md")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        progs = {}
        for n in sizes:
            path = work / f"bench_{n // 1_000_000}M.gcode"
            if not path.exists():
                t0 = time.perf_counter()
                got = generate(path, n)
                print(f"generated {path.name}: {got} lines, {path.stat().st_size / 1e6:.0f} MB "
                      f"in {time.perf_counter() - t0:.1f} s", flush=True)
            progs[n] = path
        for n, path in ({} if args.skip_simulate else progs).items():
            r = timed(mnslice("simulate", "--json", str(path)), stdout=subprocess.PIPE)
            rows.append((f"simulate --json, {n / 1e6:g} M lines", r, "<= 1 GiB" +
                         (", <= 20 s" if n == 5_000_000 else "")))
            print(rows[-1][0], f"{r['wall']:.1f} s", f"cpu {r['cpu']:.1f} s", f"{r['rss'] / GIB:.2f} GiB",
                  f"all {r['tree'] / GIB:.2f} GiB", flush=True)
        if not args.skip_mesh:
            stl = SHARED / "models" / "counter.unitsmm.STL"
            if stl.exists():
                prog = work / "counter_square4.gcode"
                if not prog.exists():
                    subprocess.run(mnslice("slice", str(stl), "--scale", "0.6", "--config",
                                           "square4", "-o", str(prog), "-q"), check=True)
                r = timed(mnslice("simulate", "--json", "--mesh", str(stl), str(prog)))
                rows.append(("simulate --mesh, counter x0.6 square4", r, "<= 1.5 GiB"))
                print(rows[-1][0], f"{r['wall']:.1f} s", f"cpu {r['cpu']:.1f} s", f"{r['rss'] / GIB:.2f} GiB",
                  f"all {r['tree'] / GIB:.2f} GiB", flush=True)
        if not args.skip_view and 5_000_000 in progs:
            page = work / "bench_5M.html"
            r = timed(mnslice("view", "--html", str(page), str(progs[5_000_000])))
            opened = chromium_open(page, work / "bench_5M.png") if r["rc"] == 0 else None
            r["extra"] = (f"page {page.stat().st_size / 1e6:.0f} MB, chromium "
                          + ("n/a" if opened is None else f"{opened:.1f} s")) if page.exists() else ""
            rows.append(("view --html, 5 M lines", r, "<= 1.5 GiB, opens <= 10 s"))
            print(rows[-1][0], f"{r['wall']:.1f} s", f"{r['rss'] / GIB:.2f} GiB", r["extra"], flush=True)
    write_results(args.out, args.label, rows)
    return 0


def write_results(out: Path, label: str, rows) -> None:
    head = f"## {label}\n"
    table = [head, f"{os.cpu_count()} cores; load is the 1-minute load average before each run "
             "(the machine is shared); CPU s is user + system time of the child.\n", "| run | wall s | CPU s | peak RSS GiB (largest process) | peak RSS GiB (all processes) | exit | load | target | notes |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    for name, r, target in rows:
        table.append(f"| {name} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['rss'] / GIB:.2f} | {r.get('tree', 0) / GIB:.2f} | {r['rc']} | {r['load']} "
                     f"| {target} | {r.get('extra', '')} |")
    text = out.read_text() if out.exists() else "# benchmarks/bench_simulate.py\n\n"
    parts = re.split(r"(?m)^(?=## )", text)
    parts = [p for p in parts if not p.startswith(head)]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(parts).rstrip("\n") + "\n\n" + "\n".join(table) + "\n")


if __name__ == "__main__":
    sys.exit(main())
