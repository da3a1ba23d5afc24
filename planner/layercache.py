"""Layers that repeat: a layer whose regions equal an earlier layer's is not planned again.

Most real parts repeat their sections for many layers (a box's walls, a plate's posts, a
cube's sides). The layer plan depends on the layer's regions and on its index and height only
through a few rules, so two layers with the same :func:`layer_key` get the same plan, row for
row, up to their index and height on the ``;LAYER:`` / ``;Z:`` lines and the Z of their rows
(:func:`restamped`):

- the first layer's own speeds (``index == 0``);
- the rectilinear infill turning every other layer, honeycomb every third and every other
  (``index % 6``; :func:`index_period`);
- E from the layer height;
- gyroid rows from Z (the key holds Z itself for that pattern).

The key is a digest of every field of the regions (numpy arrays byte for byte, shapely
geometries as WKB, numbers by ``repr``); a field of any other type makes the layer not
cacheable, so it is planned as before. The cache is per :class:`~.choose.LayerChooser`
(per process): a program is byte-identical with or without it, for any jobs.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections import OrderedDict
from dataclasses import replace

import numpy as np
import shapely

from mnslice.slicer.model import Layer, LayerRegions

#: layer plans one chooser keeps (a part's repeated sections come in runs)
CACHE_SIZE = 32


def feed_digest(h, value) -> None:
    """Add ``value`` (arrays, geometries, numbers, strings, None, tuples, dataclasses) to the
    hash ``h``; ``TypeError`` for any other type."""
    if value is None:
        h.update(b"N")
    elif isinstance(value, np.ndarray):
        h.update(b"A" + str(value.dtype).encode() + repr(value.shape).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, shapely.Geometry):
        h.update(b"G" + shapely.to_wkb(value, hex=False, output_dimension=2, include_srid=False))
    elif isinstance(value, (bool, int, float, str, np.integer, np.floating)):
        h.update(b"V" + type(value).__name__.encode() + repr(value).encode())
    elif isinstance(value, (tuple, list)):
        h.update(b"T" + str(len(value)).encode())
        for item in value:
            feed_digest(h, item)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(b"D" + type(value).__name__.encode())
        for f in dataclasses.fields(value):
            feed_digest(h, getattr(value, f.name))
    else:
        raise TypeError(f"no digest of a {type(value).__name__}")


def index_period(pattern: str) -> int:
    """After how many layers the plan of an equal section repeats, by the infill pattern (its
    rows from Z for ``gyroid``: see :func:`layer_key`)."""
    return 6 if pattern == "honeycomb" else 2


def layer_key(reg: LayerRegions, pattern: str) -> bytes | None:
    """A digest of everything the layer's plan depends on (see the module) for infill
    ``pattern``, or None where a field cannot be digested."""
    layer = reg.layer
    h = hashlib.blake2b(digest_size=20)
    try:
        feed_digest(h, (layer.index == 0, layer.index % index_period(pattern), layer.height,
                  layer.z if pattern == "gyroid" else None))
        feed_digest(h, (layer.region, layer.support, layer.support_interface))
        for f in dataclasses.fields(reg):
            if f.name != "layer":
                feed_digest(h, getattr(reg, f.name))
    except TypeError:
        return None
    return h.digest()


def restamped(tp, layer: Layer):
    """Toolpath ``tp`` (planned for an equal layer) as laid on ``layer``: its index, Z and
    heights; every array its own copy."""
    if tp is None:
        return None
    return replace(tp, index=layer.index, print_z=layer.z, height=layer.height,
                   kind=tp.kind.copy(), words=tp.words.copy(), xy=tp.xy.copy(), u=tp.u.copy(),
                   z=np.where(np.isnan(tp.z), tp.z, layer.z), feed=tp.feed.copy(), e=tp.e.copy(),
                   feature=tp.feature.copy(), width=tp.width.copy())


class RecentCache:
    """The last values put, by key (least recently used out first); a key of None is never kept."""

    def __init__(self):
        self._kept: OrderedDict = OrderedDict()

    def get(self, key):
        if key is None or key not in self._kept:
            return None
        self._kept.move_to_end(key)
        return self._kept[key]

    def put(self, key, value, size: int) -> None:
        """Keep ``value`` under ``key``, and at most ``size`` values."""
        if key is None:
            return
        self._kept[key] = value
        while len(self._kept) > size:
            self._kept.popitem(last=False)

    def kept(self, key, make, size: int):
        """The value kept under ``key`` (None too), else ``make()``'s, then kept (``size``)."""
        if key in self._kept:
            self._kept.move_to_end(key)
            return self._kept[key]
        value = make()
        self.put(key, value, size)
        return value


class LayerCache(RecentCache):
    """The last ``CACHE_SIZE`` layer choices by :func:`layer_key`."""

    def __init__(self, pattern: str):
        super().__init__()
        self.pattern = pattern

    def key(self, reg: LayerRegions) -> bytes | None:
        return layer_key(reg, self.pattern)

    def put(self, key: bytes | None, value, size: int | None = None) -> None:
        super().put(key, value, CACHE_SIZE if size is None else size)
