"""Numeric tolerances shared across the code: one place for each (as trimesh's ``constants.py``).

Units are the program's: mm for X/Y/Z and filament, degrees for U.
"""

#: an axis that changes by no more than this has not moved ("is this a move": X, Y, Z or U)
MOVE_TOL = 1e-9
#: two piece ends closer than this (mm, Euclidean) meet: the pieces join into one polyline
JOIN_TOL = 1e-6
#: filament (mm) the retract / prime balance may be off by (written E values are rounded)
E_TOL = 1e-4
#: mm: a depositing move that turns U is sampled within this of its curve (below w / 20)
CURVE_TOL = 0.01
#: mm: an arc (``G2``/``G3``) is read as chords that stray at most this far from it
ARC_TOL = 0.002

#: Seam vertices whose distances to the seam hint differ by less than this (mm) tie; the
#: left-most wins (``planner.loops.rotate_to_start``). Well below any bead, well above the
#: rounding of offset polygons' coordinates.
SEAM_TIE_TOL = 1e-6
#: mm: the fixed-precision grid beads are united on. GEOS's floating-point overlay can return a
#: whole bead as the overlap of two that only touch (edges 1e-15 mm apart): fixed_top's layer 49
#: read 3.4 % overlap that way, 0.1 % on this grid.
GEOS_GRID = 1e-5

#: mm: gaps up to this wide between the beads of a layer still hold the layer above (air share)
AIR_GAP = 3.0
#: mm: support this far below a layer's bottom still holds it (the support's contact gap)
SUPPORT_CONTACT = 0.5
