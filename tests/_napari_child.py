"""Run by tests/test_napari.py under Xvfb: open a store in napari, report layers, screenshot.

Usage: python _napari_child.py STORE OUT.json OUT.png
"""

import json
import sys

import numpy as np


def _stats(shot):
    """Statistics of a screenshot: how much of it is not background, and its colours."""
    rgb = np.asarray(shot[..., :3], dtype=np.float64)
    bg = np.median(rgb.reshape(-1, 3), axis=0)            # the canvas around the model
    lit = np.abs(rgb - bg).sum(axis=-1) > 30
    return {"std": float(rgb.std()), "lit_fraction": float(lit.mean()),
            "lit_mean": [float(v) for v in (rgb[lit].mean(axis=0) if lit.any() else bg)],
            "colours": int(len(np.unique((rgb[lit] // 16).astype(int), axis=0)))}


def _full(layer):
    """The full-resolution data of a layer (level 0 of a pyramid)."""
    return layer.data[0] if layer.multiscale else layer.data


def main(store, out_json, out_png):
    import napari
    viewer = napari.Viewer(show=True)    # a shown canvas: a hidden one renders black
    viewer.open(store, plugin="napari-ome-zarr")
    report = {"axis_labels": list(viewer.dims.axis_labels), "layers": []}
    for layer in viewer.layers:
        entry = {
            "type": type(layer).__name__, "name": layer.name,
            "shape": list(layer.data.shape), "scale": [float(s) for s in layer.scale],
            "translate": [float(s) for s in layer.translate],
            "units": [str(u) for u in layer.units], "visible": bool(layer.visible),
            "frame1_sum": float(np.nansum(np.asarray(_full(layer)[1], dtype=np.float64))),
            "multiscale": bool(layer.multiscale),
            "level_shapes": ([list(d.shape) for d in layer.data] if layer.multiscale
                             else [list(layer.data.shape)])}
        if type(layer).__name__ == "Image":
            entry["contrast_limits"] = [float(c) for c in layer.contrast_limits]
            entry["colormap"] = layer.colormap.name
        report["layers"].append(entry)
    # the picture as napari first shows it, nothing changed: the store's defaults
    report["current_step"] = [int(s) for s in viewer.dims.current_step]
    report["time_range"] = [float(x) for x in viewer.dims.range[0]]
    report["defaults"] = _stats(viewer.screenshot(canvas_only=True))
    viewer.dims.set_current_step(0, viewer.layers[0].data.shape[0] - 1)   # the time slider
    report["defaults_last"] = _stats(viewer.screenshot(canvas_only=True))
    img = viewer.layers[0]
    img.colormap, img.rendering = "magma", "mip"
    lo, hi = np.nanpercentile(np.asarray(_full(img)[-1]), [1, 99])
    img.contrast_limits = (float(lo), float(hi))
    viewer.layers[1].visible = False
    viewer.dims.ndisplay = 3
    viewer.dims.set_current_step(0, img.data.shape[0] - 1)
    viewer.reset_view()
    viewer.camera.angles = (0.0, 35.0, 55.0)   # after reset_view, which resets them
    shot = viewer.screenshot(canvas_only=True)
    from PIL import Image
    im = Image.fromarray(shot[..., :3])
    im.thumbnail((360, 360))
    im.quantize(64).save(out_png, optimize=True)      # a small PNG for docs/
    report["screenshot_std"] = float(np.asarray(im, dtype=np.float64).std())
    with open(out_json, "w") as fh:
        json.dump(report, fh)
    viewer.close()


if __name__ == "__main__":
    main(*sys.argv[1:4])
