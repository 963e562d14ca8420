"""Voxelization: IGA frames to owner labels, parametric coordinates and field values.

Pipeline per frame (paper Sections 3-4): Bézier extraction -> axis-aligned ray
grid -> ray/face crossings (``newton`` or ``watertight``) -> per-patch infill
-> parametric coordinates by Newton continuation along each ray -> fields.
"""
