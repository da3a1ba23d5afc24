"""Regions to passes: the multi-nozzle process plan (head geometry, passes, ordering)."""
