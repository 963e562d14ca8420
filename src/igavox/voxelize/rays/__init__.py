"""The ray stages of a frame: owner labels, parametric coordinates and fields per voxel.

:mod:`.infill` pairs the crossings into per-patch intervals (owner labels),
:mod:`.invert` finds the parametric coordinates of every owned voxel by
Newton continuation along the rays (:mod:`.pointinv` the point solver),
:mod:`.fields` evaluates the fields (exact, Shepard, nearest) from the tables
of :mod:`.field_inputs`; :mod:`.cpu` runs them on the CPU (the CUDA twin is
:mod:`igavox.voxelize.cuda.rays`).
"""
