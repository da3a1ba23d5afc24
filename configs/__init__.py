"""The shipped presets (package data ``mnslice.presets``): ``mnslice presets`` lists them,
``--config NAME`` picks one (see ``mnslice.shipped``)."""
