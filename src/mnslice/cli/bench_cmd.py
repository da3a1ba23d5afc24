"""`mnslice bench` (not yet implemented)."""
