"""The sample models (package data ``mnslice.models``); ``make_models.py`` regenerates them
(run it as a script; importing it only defines its functions)."""
