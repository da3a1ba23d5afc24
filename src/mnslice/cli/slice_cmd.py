"""`mnslice slice PART --config C.toml` (also `mnslice PART ...`)."""
