"""World corners and face normals of a tag map's tags, computed once per map.

The tag pose and the corner update need them at every frame; a ``TagMap`` is immutable
(frozen), so the table is kept on the map itself.
"""

from __future__ import annotations

import numpy as np

from calibration_store.schema import TagMap

# Each corner's neighbour along the quad, TL -> TR -> BR -> BL -> TL (``np.roll(corners, -1)``'s
# order as an index: one fancy index instead of a roll's copies, where the edges are wanted a frame)
NEXT_CORNER = np.array([1, 2, 3, 0])


def tag_geometry(tagmap: TagMap) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """id -> (corners (4, 3) TL, TR, BR, BL in world, the face normal repeated (4, 3)); read-only."""
    table = tagmap.__dict__.get("_tag_geometry")
    if table is None:
        table = {}
        for t in tagmap.tags:
            corners = t.corners_world()
            normals = np.repeat(t.T_world_tag.R[:, 2][None, :], 4, axis=0)
            corners.flags.writeable = normals.flags.writeable = False
            table[t.id] = (corners, normals)
        object.__setattr__(tagmap, "_tag_geometry", table)  # a cache, not a field
    return table


def tag_map_sigmas(tagmap: TagMap) -> dict[int, np.ndarray]:
    """id -> the tag's pose 1-sigma (6,): position (m) and orientation (rad) along / about the
    world axes, for the tags of a surveyed map that carry them (empty for a map without); read-only."""
    table = tagmap.__dict__.get("_tag_sigmas")
    if table is None:
        table = {}
        for t in tagmap.tags:
            if t.sigma_position_m is None and t.sigma_orientation_rad is None:
                continue
            sig = np.concatenate([np.asarray(t.sigma_position_m or (0.0, 0.0, 0.0), float),
                                  np.asarray(t.sigma_orientation_rad or (0.0, 0.0, 0.0), float)])
            sig.flags.writeable = False
            table[t.id] = sig
        object.__setattr__(tagmap, "_tag_sigmas", table)  # a cache, not a field
    return table
