"""Carving methods: the visual hull and the photo-consistency family, sharing one projection rule.

projection.py owns the pixel rule; visual_hull.py carves by silhouettes; consistency.py holds the
photo-consistency tests; visibility.py (item buffers) and sweep.py (layered visibility masks) give the
photo methods their visibility; voxel_coloring.py, space_carving.py and gvc.py are the methods.
"""
from __future__ import annotations

from ..errors import InputError


def photo_method(name: str):
    """The carving function of a photo method: f(views, grid, start, test) -> CarveResult."""
    from .gvc import gvc
    from .space_carving import space_carving
    from .voxel_coloring import voxel_coloring

    methods = {"voxel_coloring": voxel_coloring, "space_carving": space_carving, "gvc": gvc}
    try:
        return methods[name]
    except KeyError:
        raise InputError(f"method: expected one of {', '.join(methods)}, got {name!r}") from None
