"""`mnslice firmware --config C.toml`."""
