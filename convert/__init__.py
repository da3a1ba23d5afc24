"""Convert another slicer's one-nozzle program for the multi-nozzle head (``mnslice convert``)."""

from .run import ConvertResult, conversion_config, convert_program
from .source import FLAVORS, SourceProgram, detect_flavor, read_source

__all__ = ["FLAVORS", "ConvertResult", "SourceProgram", "conversion_config", "convert_program",
           "detect_flavor", "read_source"]
