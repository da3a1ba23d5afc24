"""`mnslice view` (not yet implemented)."""
