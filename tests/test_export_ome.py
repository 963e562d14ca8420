"""The store for other readers: tensorstore reads it (Zarr v3) and ome-zarr-models
validates its OME-NGFF metadata; both equal what zarr-python reads."""

import numpy as np
import pytest

from igavox.store import FieldSpec, StoreSpec, VoxelStore
from igavox.grid import VoxelGrid

ts = pytest.importorskip("tensorstore", reason="tensorstore is not installed (test extra)")


def make(path):
    grid = VoxelGrid(origin=(-1.0, 0.0, 3.0), spacing=0.5, shape=(9, 7, 5))
    spec = StoreSpec(grid=grid, frame_indices=(0, 1, 2), times=(0.0, 0.5, 1.0),
                     fields=(FieldSpec(name="p", units="kPa"),
                             FieldSpec(name="q", units="1", dtype="float16")),
                     length_unit="mm", time_unit="s")
    st = VoxelStore.create_or_resume(path, spec)
    Z, Y, X = grid.array_shape
    rng = np.random.default_rng(5)
    for i in range(3):
        lab = (rng.uniform(size=(Z, Y, X)) < 0.4).astype(np.uint16) * (i + 1)
        v = np.where(lab > 0, rng.normal(size=(Z, Y, X)), np.nan)
        st.write_frame(i, lab, {"p": v.astype(np.float32), "q": v})
    st.finalize()
    return st


def test_tensorstore_reads_every_array(tmp_path):
    import zarr
    path = str(tmp_path / "s.zarr")
    make(path)
    root = zarr.open_group(path, mode="r")
    for name in ("fields/p", "fields/q", "labels/patches/0"):
        arr = ts.open({"driver": "zarr3", "kvstore": {"driver": "file",
                                                      "path": f"{path}/{name}"}}).result()
        got = arr.read().result()
        want = root[name][:]
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
        assert list(arr.domain.labels) == ["t", "z", "y", "x"]


def test_ome_zarr_models_validate(tmp_path):
    import zarr
    from ome_zarr_models import open_ome_zarr
    from ome_zarr_models.v05.image import Image
    from ome_zarr_models.v05.image_label import ImageLabel
    path = str(tmp_path / "s.zarr")
    make(path)
    img = open_ome_zarr(path, version="0.5")
    assert isinstance(img, Image)
    ms = img.ome_attributes.multiscales[0]
    assert [a.name for a in ms.axes] == ["t", "z", "y", "x"]
    scale = ms.datasets[0].coordinateTransformations[0].scale
    assert list(scale) == [0.5, 0.5, 0.5, 0.5]
    lab = open_ome_zarr(zarr.open_group(f"{path}/labels/patches", mode="r"), version="0.5")
    assert isinstance(lab, ImageLabel)
