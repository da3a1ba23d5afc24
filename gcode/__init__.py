"""Programs: write contract G-code, read it back, simulate every nozzle, estimate time, draw."""
