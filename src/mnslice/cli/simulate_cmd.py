"""`mnslice simulate` (not yet implemented)."""
