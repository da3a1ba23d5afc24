"""Reading a program back: simulation, print time, the deposition check and the summary."""
