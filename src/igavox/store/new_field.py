"""Adding a field to a done store frame by frame (``VoxelStore.add_field``)."""

from __future__ import annotations

from typing import Any, Callable

from ..errors import IgavoxError
from .create import io_errors as _io, new_field_array
from .integrity import spec_diff as _spec_diff
from .digests import array_dir, chunk_digests
from .pyramid import level_path, n_levels_of, pyramid
from .spec import FieldSpec, _ranges

__all__ = ["add_field"]


def add_field(store, spec: FieldSpec, values: Callable[[int, dict], Any], *,
              overwrite: bool = False) -> bool:
    """See :meth:`igavox.store.VoxelStore.add_field`."""
    store._need_writable()
    loc, m = f"{store.path}: field {spec.name!r}", store._meta
    pend = store.pending()
    if pend:
        raise IgavoxError(f"{store.path}: frames {_ranges(pend)} are not voxelized yet; "
                          "finish voxelizing (run it again to resume) before adding fields")
    if spec.name in {f.name for f in store.spec.fields}:
        raise IgavoxError(f"{loc}: voxelized with the store; choose another name")
    added = {d["name"]: d for d in m["added_fields"]}
    adding = {d["name"]: d for d in m["adding"]}
    if spec.name in added and added[spec.name] == spec.to_dict() and not overwrite:
        return False
    if (spec.name in added or (spec.name in adding and adding[spec.name]
                               != spec.to_dict())) and not overwrite:
        how = " (half added)" if spec.name in adding else ""
        raise IgavoxError(f"{loc}: exists{how} with other settings "
                          f"({_spec_diff(added.get(spec.name) or adding[spec.name], spec)}); "
                          "use --overwrite to replace it")
    if spec.name in added or spec.name not in adding or adding[spec.name] != spec.to_dict():
        m["added_fields"] = [d for d in m["added_fields"] if d["name"] != spec.name]
        m["adding"] = [d for d in m["adding"] if d["name"] != spec.name]
        for r in m["frames"]:
            r["stats"].pop(spec.name, None)
            for lev in range(n_levels_of(store.spec)):
                for part in ("chunks", "digests"):
                    r.get(part, {}).pop(level_path(f"fields/{spec.name}", lev), None)
        store._save()    # forget the old field before its array is replaced
        for lev in range(n_levels_of(store.spec)):
            for empty in (False, True):
                store._arrays.pop((level_path(f"fields/{spec.name}", lev), empty), None)
        with _io(loc, "create the array"):
            new_field_array(store._group, store.spec, spec)
        m["adding"].append(spec.to_dict())
        store._save()
    for i, r in enumerate(m["frames"]):
        if spec.name in r["stats"]:
            continue
        floc = f"{store.path}: frame {i}"
        v, st = store._cast(floc, spec, values(i, store.read_frame(i, fields=())))
        base, empty = f"fields/{spec.name}", st["inside_voxels"] == 0
        with _io(floc):
            arrays = [v, *pyramid(v, n_levels_of(store.spec), labels=False)]
            for lev, a in enumerate(arrays):
                name = level_path(base, lev)
                store._array(name, empty)[i] = a
                keys = store.chunk_keys(name, i)
                r.setdefault("chunks", {})[name] = keys
                if "digests" in r:     # a record that checks its chunks checks this one too
                    r["digests"][name] = chunk_digests(array_dir(store.path, name), keys)
        r["stats"][spec.name] = st
        store._save()
    m["adding"] = [d for d in m["adding"] if d["name"] != spec.name]
    m["added_fields"].append(spec.to_dict())
    store._save()
    return True
