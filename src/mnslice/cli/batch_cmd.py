"""`mnslice batch` (not yet implemented)."""
