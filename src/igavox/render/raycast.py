"""The offline ray caster: a resolved view of one frame to an image (docs/view.md)."""

from __future__ import annotations

import numpy as np

from ..errors import IgavoxError
from ..view.defaults import DEFAULT_SIZE, camera_basis, resolve
from ..view.spec import ViewSpec
from ..view.tables import iso_value, label_table, transfer_function, visible_patches
from .params import (PLANE_KIND, PLANE_NORMAL, PLANE_OPACITY, PLANE_POINT, PLANE_WIDTH,
                     pack_params)

__all__ = ["raycast", "to_rgb8", "Renderer", "render_frame", "resolve_color", "EARLY_STOP"]

#: a ray stops once its opacity reaches this (docs/view.md rule 10)
EARLY_STOP = 0.99


def _params(spec: ViewSpec, grid, size, vrange, crange=None) -> np.ndarray:
    """The kernel's parameter vector (:mod:`igavox.render.params`) of a resolved view."""
    cam, sh = spec.camera, spec.shading
    f, r, u = camera_basis(cam)
    w, h = size
    return pack_params(
        cam_pos=cam.position, cam_fwd=f, cam_right=r, cam_up=u,
        fov_tan=np.tan(np.radians(cam.fov) / 2), aspect=w / h, ortho_scale=cam.ortho_scale,
        ortho=cam.projection == "orthographic", grid_origin=grid.origin,
        voxel_size=grid.spacing, step=spec.step, vmin=vrange[0], vmax=vrange[1],
        labels_view=spec.mode == "labels", volume_on=spec.volume,
        hidden_on=bool(spec.labels.hidden), shade_on=sh.enabled, ambient=sh.ambient,
        diffuse=sh.diffuse, specular=sh.specular, shininess=sh.shininess,
        stop_opacity=EARLY_STOP, grid_shape=grid.shape, iso_on=spec.mode == "iso",
        iso_value=iso_value(spec) if spec.mode == "iso" else 0.0,
        iso_opacity=spec.iso.opacity, iso_color_on=crange is not None,
        cmin=crange[0] if crange else 0.0, cmax=crange[1] if crange else 1.0)


def _planes(spec: ViewSpec) -> np.ndarray:
    """The kernel's plane rows (:mod:`igavox.render.params`): the enabled planes."""
    enabled = [p for p in spec.planes if p.enabled]
    PL = np.zeros((len(enabled), PLANE_WIDTH), np.float64)
    for row, p in zip(PL, enabled):
        row[PLANE_NORMAL:PLANE_NORMAL + 3] = p.normal
        row[PLANE_POINT:PLANE_POINT + 3] = p.point
        row[PLANE_KIND] = p.mode == "slice"
        row[PLANE_OPACITY] = p.opacity
    return PL


#: edge of an image tile in pixels: a tile's rays share their voxels in the CPU caches
TILE = 16


def _tiles(W: int, H: int, tile: int = TILE) -> np.ndarray:
    """(n, 4) int64 tiles ``j0, j1, i0, i1`` covering the image, row-major."""
    js, is_ = np.arange(0, H, tile), np.arange(0, W, tile)
    j0, i0 = (a.ravel() for a in np.meshgrid(js, is_, indexing="ij"))
    return np.ascontiguousarray(np.stack([j0, np.minimum(j0 + tile, H), i0,
                                          np.minimum(i0 + tile, W)], axis=1), np.int64)


def _padded(buffers, key, shape, dtype, fill, interior=None):
    """A (Z+2, Y+2, X+2) array with ``fill`` around and ``interior`` inside (reused); with
    no ``interior``, the caller writes the inside itself."""
    buf = None if buffers is None else buffers.get(key)
    if buf is None or buf.shape != shape or buf.dtype != dtype:
        buf = np.full(shape, fill, dtype)
        if buffers is not None:
            buffers[key] = buf
    if interior is not None:
        buf[1:-1, 1:-1, 1:-1] = interior   # the border is never written: stays ``fill``
    return buf


def _scratch(buffers, key, shape, dtype) -> np.ndarray:
    """An uninitialized array kept in ``buffers`` between calls (fresh pages cost a page
    fault and a zeroed page each: a tenth of a 1080p frame)."""
    buf = None if buffers is None else buffers.get(key)
    if buf is None or buf.shape != shape or buf.dtype != dtype:
        buf = np.empty(shape, dtype)
        if buffers is not None:
            buffers[key] = buf
    return buf


def raycast(spec: ViewSpec, grid, *, field=None, labels=None, color=None, size=None,
            buffers: dict | None = None) -> np.ndarray:
    """Ray cast one frame's arrays with a resolved view.

    Parameters
    ----------
    spec : ViewSpec
        Resolved (:func:`igavox.view.resolve`: camera, range and density set).
    grid : VoxelGrid
        The store's grid.
    field : (Z, Y, X) float, optional
        The field shown (NaN outside); required in the field view.
    labels : (Z, Y, X) int, optional
        Patch + 1 (0 outside); required in the label view and for hidden patches.
    color : (Z, Y, X) float, optional
        The field colouring the isosurface (``iso.color_field``; its range
        ``iso.color_range`` must be set).
    size : (2,) int, optional
        ``(width, height)``; default ``spec.size`` or 1920x1080.
    buffers : dict, optional
        Keeps the padded volumes, scratch arrays and the output image between
        calls (frames of one animation): the image returned is then
        overwritten by the next call with the same dict.

    Returns
    -------
    (H, W, 4) float64
        Premultiplied RGB and opacity ``A`` of every pixel (before the background).
    """
    from .kernels import render_tiles
    from ..threads import n_threads, run_chunks
    from .occupancy import BLOCK, block_occupancy
    W, H = size or spec.size or DEFAULT_SIZE
    shape = grid.array_shape
    padded = tuple(n + 2 for n in shape)
    labels_view = spec.mode == "labels"
    need_labels = labels_view or bool(spec.labels.hidden)
    if spec.camera.position is None or spec.range is None and not labels_view:
        raise IgavoxError("render: the view is not resolved (camera or range missing); "
                          "use igavox.view.resolve(spec, store)")
    if need_labels:
        if labels is None:
            raise IgavoxError("render: the label view and hidden patches need the labels")
        labels = np.asarray(labels)
        if labels.shape != shape:
            raise IgavoxError(f"render: labels are {labels.shape}, the grid is {shape}")
        lab = _padded(buffers, "labels", padded, np.uint32, 0, labels)
        n_patches = int(labels.max()) if labels.size else 0
    else:
        lab, n_patches = np.zeros((1, 1, 1), np.uint32), 0
    vis = np.ascontiguousarray(visible_patches(spec, n_patches))
    ltab = np.ascontiguousarray(label_table(spec, n_patches), dtype=np.float32)
    if labels_view:
        vol = src = np.zeros((1, 1, 1), np.float32)
        tf = np.zeros((256, 4), np.float32)
        vrange = (0.0, 1.0)
    else:
        if field is None:
            raise IgavoxError("render: the field view needs the field's values")
        field = np.asarray(field)
        if field.shape != shape:
            raise IgavoxError(f"render: field is {field.shape}, the grid is {shape}")
        # the padded copy is written by block_occupancy, in its pass over the field
        vol = _padded(buffers, "field", padded, np.float32, np.nan)
        src = np.ascontiguousarray(field, np.float32)
        t = transfer_function(spec)
        tf, vrange = np.ascontiguousarray(t.table), (t.vmin, t.vmax)
    crange, cvol = None, np.full((1, 1, 1), np.nan, np.float32)
    if spec.mode == "iso" and spec.iso.color_field is not None:
        if color is None or spec.iso.color_range is None:
            raise IgavoxError("render: an isosurface coloured by a field needs that field's "
                              "values and iso.color_range (igavox.render.Renderer fills it in)")
        color = np.asarray(color)
        if color.shape != shape:
            raise IgavoxError(f"render: color field is {color.shape}, the grid is {shape}")
        cvol = _padded(buffers, "color", padded, np.float32, np.nan, color)
        crange = spec.iso.color_range
    occ_tf = tf
    if spec.mode == "iso":
        # a crossing lies between two samples, which may sit in blocks whose own values
        # miss the iso value: only blocks with no finite value are skipped
        occ_tf = tf.copy()
        occ_tf[:, 3] = 1.0
    blocks = tuple(-(-n // BLOCK) for n in (lab if labels_view else vol).shape)
    occ = _scratch(buffers, "blocks", blocks, np.uint8)
    block_occupancy(src, lab, vis, labels_view, vol, BLOCK, occ_tf, float(vrange[0]),
                    float(vrange[1]), occ)
    img = _scratch(buffers, "image", (H, W, 4), np.float64)     # every pixel is written
    tab = np.zeros((256, 8), np.float64)
    tab[:, :4] = tf
    tab[:-1, 4:] = tab[1:, :4] - tab[:-1, :4]
    P, PL, tiles = _params(spec, grid, (W, H), vrange, crange), _planes(spec), _tiles(W, H)
    # threads take chunks of tiles from a queue (tiles over the model cost far more than
    # others); 16 chunks a thread balance them, and keep the calls' own cost (~30 us of
    # argument checks each) out of the way
    run_chunks(lambda a, b: render_tiles(vol, cvol, lab, vis, occ, tf, tab, ltab, P, PL, tiles, a, b,
                                         img), len(tiles), -(-len(tiles) // (16 * n_threads())))
    return img


def to_rgb8(img: np.ndarray, background) -> np.ndarray:
    """(H, W, 3) uint8 of a premultiplied image over ``background`` (rule 13 of docs/view.md)."""
    bg = np.asarray(background, np.float64)
    rgb = img[..., :3] + (1.0 - img[..., 3:4]) * bg
    return np.floor(np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def resolve_color(spec: ViewSpec, store) -> ViewSpec:
    """The isosurface's colour field checked against the store, its range filled in (the
    field's global range, :func:`igavox.view.defaults.default_range`)."""
    cf = spec.iso.color_field
    if cf is None:
        return spec
    names = [f.name for f in store.fields]
    if cf not in names:
        raise IgavoxError(f"{store.path}: iso.color_field: no field {cf!r} (the store has "
                          f"{', '.join(names) or 'no fields'})")
    if spec.iso.color_range is not None:
        return spec
    from ..view.defaults import default_range
    st = store.field_stats.get(cf, {})
    lo, hi = default_range(st.get("min"), st.get("max"))
    return spec.replace(iso=dict(spec.iso.to_dict(), color_range=[lo, hi]))


class Renderer:
    """Renders frames of one store with one view (resolved once).

    Parameters
    ----------
    store : VoxelStore
    spec : ViewSpec, optional
        Default: the store's default view.
    size : (2,) int, optional
        ``(width, height)``; default ``spec.size`` or 1920x1080.
    """

    def __init__(self, store, spec: ViewSpec | None = None, *, size=None):
        spec = spec or ViewSpec()
        self.size = tuple(size or spec.size or DEFAULT_SIZE)
        self.store = store
        self.spec = resolve_color(resolve(spec, store, size=self.size), store)
        self._buffers: dict = {}

    def rgba(self, frame: int) -> np.ndarray:
        """(H, W, 4) float64 premultiplied RGB and opacity of stored frame ``frame``.

        The array is reused by the next call (``.copy()`` it to keep it).
        """
        s = self.spec
        need_labels = s.mode == "labels" or bool(s.labels.hidden)
        fields = () if s.mode == "labels" else (s.field,)
        cf = s.iso.color_field if s.mode == "iso" else None
        if cf is not None and cf not in fields:
            fields += (cf,)
        data = self.store.read_frame(frame, fields=fields)
        return raycast(s, self.store.spec.grid, size=self.size,
                       field=data["fields"].get(s.field) if fields else None,
                       labels=data["labels"] if need_labels else None,
                       color=data["fields"].get(cf) if cf is not None else None,
                       buffers=self._buffers)

    def image(self, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 of stored frame ``frame`` with the colour bar and time label."""
        from .overlay import draw_overlays
        img = to_rgb8(self.rgba(frame), self.spec.background)
        return draw_overlays(img, self.spec, self.store, frame)


def render_frame(store, spec: ViewSpec | None = None, *, frame: int | None = None,
                 size=None) -> np.ndarray:
    """Render one frame of a store: ``(H, W, 3)`` uint8.

    Parameters
    ----------
    store : VoxelStore
    spec : ViewSpec, optional
        The view (default: the store's default view).
    frame : int, optional
        Stored frame (default ``spec.frame``).
    size : (2,) int, optional
        ``(width, height)`` (default ``spec.size`` or 1920x1080).
    """
    r = Renderer(store, spec, size=size)
    return r.image(r.spec.frame if frame is None else frame)
