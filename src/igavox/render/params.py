"""The slots of the ray caster's parameter vector ``P`` and of its plane rows ``PL``.

:func:`igavox.render.kernels.render_tiles` takes the view as one float64
vector ``P`` (one array argument: one compiled signature whatever the view)
and the enabled planes as the rows of an ``(n, PLANE_WIDTH)`` float64 array.
The names below are the only way the Python side writes them
(:func:`pack_params`, ``raycast._planes``) and the kernels read them
(``P[FOV_TAN]``, ``P[CAM_POS + 1]``).  numba freezes module-level integers as
compile-time constants, so a named read costs what a literal index did.

A slot that holds a vector names its first element; the others follow
(x, y, z).  Flags are 1.0 (on) or 0.0 (off); the kernels test ``> 0.5``.

numba's cache checks only the source file of the kernel it loads, not the
modules that file imports from: after a change of a slot number here, delete
the kernels' cache (or touch ``kernels.py`` and ``sampling.py``) so that they
are compiled again.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CAM_POS", "CAM_FWD", "CAM_RIGHT", "CAM_UP", "FOV_TAN", "ASPECT", "ORTHO_SCALE",
           "ORTHO", "GRID_ORIGIN", "VOXEL_SIZE", "STEP", "VMIN", "VMAX", "LABELS_VIEW",
           "VOLUME_ON", "HIDDEN_ON", "SHADE_ON", "AMBIENT", "DIFFUSE", "SPECULAR",
           "SHININESS", "STOP_OPACITY", "GRID_SHAPE", "ISO_ON", "ISO_VALUE", "ISO_OPACITY",
           "ISO_COLOR_ON", "CMIN", "CMAX", "N_PARAMS", "SLOTS", "pack_params",
           "PLANE_NORMAL", "PLANE_POINT", "PLANE_KIND", "PLANE_OPACITY", "PLANE_WIDTH"]

# ---------------------------------------------------------------- P: the camera
#: camera position, world (3)
CAM_POS = 0
#: unit view direction (3)
CAM_FWD = 3
#: unit right vector of the image plane (3)
CAM_RIGHT = 6
#: unit up vector of the image plane (3)
CAM_UP = 9
#: tan(fov / 2), perspective
FOV_TAN = 12
#: image width / height
ASPECT = 13
#: half the image height in world units, orthographic
ORTHO_SCALE = 14
#: 1 for an orthographic camera, 0 for a perspective one
ORTHO = 15
# ---------------------------------------------------------------- P: the grid and sampling
#: world position of the grid's corner (3)
GRID_ORIGIN = 16
#: voxel edge h, world units
VOXEL_SIZE = 19
#: sampling step along a ray, in voxels
STEP = 20
#: the transfer function's range: value at table row 0
VMIN = 21
#: value at table row 255
VMAX = 22
# ---------------------------------------------------------------- P: what is drawn
#: 1 in the label view, 0 in the field view
LABELS_VIEW = 23
#: 1 when the volume is drawn (0: slices only)
VOLUME_ON = 24
#: 1 when some patches are hidden
HIDDEN_ON = 25
#: 1 with gradient shading
SHADE_ON = 26
#: Phong ambient weight
AMBIENT = 27
#: Phong diffuse weight
DIFFUSE = 28
#: Phong specular weight
SPECULAR = 29
#: Phong specular exponent
SHININESS = 30
#: a ray stops once its opacity reaches this
STOP_OPACITY = 31
#: grid shape X, Y, Z in voxels, unpadded (3)
GRID_SHAPE = 32
#: 1 in the isosurface view
ISO_ON = 35
#: the isosurface's field value
ISO_VALUE = 36
#: the isosurface's opacity
ISO_OPACITY = 37
#: 1 when the isosurface is coloured by another field
ISO_COLOR_ON = 38
#: that field's values at the colormap's ends
CMIN = 39
CMAX = 40
#: length of ``P``
N_PARAMS = 41

#: keyword of :func:`pack_params` -> (first slot, number of slots)
SLOTS = {
    "cam_pos": (CAM_POS, 3), "cam_fwd": (CAM_FWD, 3), "cam_right": (CAM_RIGHT, 3),
    "cam_up": (CAM_UP, 3), "fov_tan": (FOV_TAN, 1), "aspect": (ASPECT, 1),
    "ortho_scale": (ORTHO_SCALE, 1), "ortho": (ORTHO, 1), "grid_origin": (GRID_ORIGIN, 3),
    "voxel_size": (VOXEL_SIZE, 1), "step": (STEP, 1), "vmin": (VMIN, 1), "vmax": (VMAX, 1),
    "labels_view": (LABELS_VIEW, 1), "volume_on": (VOLUME_ON, 1), "hidden_on": (HIDDEN_ON, 1),
    "shade_on": (SHADE_ON, 1), "ambient": (AMBIENT, 1), "diffuse": (DIFFUSE, 1),
    "specular": (SPECULAR, 1), "shininess": (SHININESS, 1),
    "stop_opacity": (STOP_OPACITY, 1), "grid_shape": (GRID_SHAPE, 3),
    "iso_on": (ISO_ON, 1), "iso_value": (ISO_VALUE, 1), "iso_opacity": (ISO_OPACITY, 1),
    "iso_color_on": (ISO_COLOR_ON, 1), "cmin": (CMIN, 1), "cmax": (CMAX, 1),
}

# ---------------------------------------------------------------- PL: one row per plane
#: unit normal (3)
PLANE_NORMAL = 0
#: a point on the plane, world (3)
PLANE_POINT = 3
#: 0 for a clip plane, 1 for a slice
PLANE_KIND = 6
#: opacity of a slice
PLANE_OPACITY = 7
#: length of a row
PLANE_WIDTH = 8


def pack_params(**values) -> np.ndarray:
    """The parameter vector ``P`` from named values.

    Parameters
    ----------
    **values
        One value for every key of :data:`SLOTS` (a 3-sequence where the slot
        holds a vector, a number or bool otherwise), stored as float64.

    Returns
    -------
    (N_PARAMS,) float64

    Raises
    ------
    TypeError
        A key of :data:`SLOTS` is missing, or an unknown key is given.
    """
    missing, unknown = SLOTS.keys() - values.keys(), values.keys() - SLOTS.keys()
    if missing or unknown:
        raise TypeError(f"pack_params: missing {sorted(missing)}, unknown {sorted(unknown)}")
    P = np.zeros(N_PARAMS, np.float64)
    for name, (start, width) in SLOTS.items():
        if width == 1:
            P[start] = values[name]
        else:
            P[start:start + width] = values[name]
    return P
