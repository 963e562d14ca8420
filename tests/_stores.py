"""Every array of a voxel store, for bit-for-bit comparisons in the tests."""

from __future__ import annotations

import json
import os
import shutil

import zarr


def store_arrays(path) -> tuple[dict, dict]:
    """``(name -> array, the store's igavox metadata)`` for every data array of the
    hierarchy (names are paths such as ``fields/strain_von_mises``)."""
    out = {}
    root = zarr.open_group(path, mode="r")

    def walk(g, prefix):
        for name, a in g.arrays():
            if prefix + name != "igavox":    # layout 3's records node holds no data
                out[prefix + name] = a[...]
        for name, sub in g.groups():
            walk(sub, prefix + name + "/")
    walk(root, "")
    meta = root.attrs["igavox"]
    if meta.get("layout_version") == 3:  # the frame records in their own node
        meta = {**meta, **root["igavox"].attrs.asdict()}
    return out, meta


#: the keys of the igavox metadata that layout 3 keeps in the records node
RECORD_KEYS = ("frames", "field_stats", "timings", "complete", "added_fields", "adding")


def edit_metadata(path, change) -> None:
    """Edit a store's metadata by hand, as JSON files, whatever its layout:
    ``change(igavox metadata, root attributes)``, the metadata merged from the root
    attribute and (layout 3) the records node ``igavox``, split back as it was."""
    root_file = os.path.join(path, "zarr.json")
    node_file = os.path.join(path, "igavox", "zarr.json")
    with open(root_file) as fh:
        root = json.load(fh)
    meta = root["attributes"]["igavox"]
    split = isinstance(meta, dict) and meta.get("layout_version") == 3
    if split:
        with open(node_file) as fh:
            node = json.load(fh)
        meta = {**meta, **node["attributes"]}
        root["attributes"]["igavox"] = meta
    change(meta, root["attributes"])
    meta = root["attributes"]["igavox"]
    # split back as layout 3 keeps it (an edit to another layout keeps it all in the root)
    if split and isinstance(meta, dict) and meta.get("layout_version") == 3:
        node["attributes"] = {k: meta.pop(k) for k in RECORD_KEYS if k in meta}
        with open(node_file, "w") as fh:
            json.dump(node, fh)
    with open(root_file, "w") as fh:
        json.dump(root, fh)


def to_layout_2(path) -> None:
    """Rewrite a layout-3 store as igavox wrote stores of layout 2: the frame records and
    totals in the root attribute, no records node (the lock beside it), no display
    metadata (window, label colours)."""
    from igavox.store import StoreSpec
    from igavox.store.layout import label_attributes, ome_attribute
    with open(os.path.join(path, "igavox", "zarr.json")) as fh:
        records = json.load(fh)["attributes"]
    root_file = os.path.join(path, "zarr.json")
    with open(root_file) as fh:
        root = json.load(fh)
    meta = {k: v for k, v in root["attributes"]["igavox"].items() if k != "records"}
    meta.update(records, layout_version=2)
    for r in meta["frames"]:
        if r:
            r.pop("labels_max", None)
    spec = StoreSpec.from_dict(meta["spec"])
    root["attributes"] = {"ome": ome_attribute(spec), "igavox": meta}
    with open(root_file, "w") as fh:
        json.dump(root, fh)
    label_file = os.path.join(path, "labels", "patches", "zarr.json")
    with open(label_file) as fh:
        label = json.load(fh)
    label["attributes"]["ome"] = label_attributes(spec)[1]
    with open(label_file, "w") as fh:
        json.dump(label, fh)
    shutil.rmtree(os.path.join(path, "igavox"))
