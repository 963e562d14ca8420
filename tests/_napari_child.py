"""Run by tests/test_napari.py under Xvfb: open a store in napari, report layers, screenshot.

Usage: python _napari_child.py STORE OUT.json OUT.png
"""

import json
import sys

import numpy as np


def main(store, out_json, out_png):
    import napari
    viewer = napari.Viewer(show=True)    # a shown canvas: a hidden one renders black
    viewer.open(store, plugin="napari-ome-zarr")
    report = {"axis_labels": list(viewer.dims.axis_labels), "layers": []}
    for layer in viewer.layers:
        report["layers"].append({
            "type": type(layer).__name__, "name": layer.name,
            "shape": list(layer.data.shape), "scale": [float(s) for s in layer.scale],
            "translate": [float(s) for s in layer.translate],
            "frame1_sum": float(np.nansum(np.asarray(layer.data[1], dtype=np.float64)))})
    img = viewer.layers[0]
    img.colormap, img.rendering = "magma", "mip"
    lo, hi = np.nanpercentile(np.asarray(img.data[-1]), [1, 99])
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
