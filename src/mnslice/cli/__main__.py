from mnslice.cli import run

run()
