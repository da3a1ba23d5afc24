"""Mesh to layers and regions: load/repair/place a part, slice it, find perimeters and fill areas."""
