#!/usr/bin/env bash
# The reference programs a refactor must leave byte-identical: 4 models x 4 presets x 2 strategies
# (+ the 100 mm square with --jobs 1 and the counter x0.6 with square4), written with --jobs 2,
# and their sha256 in OUTDIR/SHA256. Compare two runs with `diff A/SHA256 B/SHA256`.
# Usage (from the repository root): benchmarks/reference_programs.sh VENV OUTDIR
# The shared meshes come from ../shared/models (missing ones fail their lines with FAIL).
set -u
V=$1; O=$2; mkdir -p "$O"
for m in models/star.stl models/two_islands.stl ../shared/models/20mm-xyz-cube.stl ../shared/models/bolt_25x8_socket.stl; do
  for p in single linear2 triangle3 square4; do
    for s in fast thesis; do
      b=$(basename "$m" .stl)_${p}_${s}
      "$V/bin/mnslice" "$m" --config "configs/$p.toml" --strategy $s -o "$O/$b.gcode" -q --jobs 2 || echo "FAIL $b"
    done
  done
done
"$V/bin/mnslice" models/square_100.stl --config configs/square4.toml -o "$O/sq100_j1.gcode" -q --jobs 1
"$V/bin/mnslice" ../shared/models/counter.unitsmm.STL --scale 0.6 --config configs/square4.toml -o "$O/counter_sq4.gcode" -q --jobs 2
(cd "$O" && sha256sum *.gcode > SHA256)
