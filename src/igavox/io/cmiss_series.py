"""Completeness of a CMISS node-file series (one frame per file), through Zinc."""

from __future__ import annotations

from ..errors import FormatError

__all__ = ["check_series"]


def check_series(S, fields, files, file_times) -> None:
    """Every node file of a series defines every node and field the mesh uses.

    Zinc merges the files into one time sequence per node: a node missing from
    one file is silently interpolated from the neighbouring times, which
    changes that frame without a word.  Each used node's time sequence of
    each field must hold every file's time.

    Parameters
    ----------
    S : igavox.io.cmiss._Sampler
        The mesh's 3-D elements and its field module.
    fields : list of zinc Field
        The geometry and every field converted.
    files, file_times : list
        The node files in frame order and their times.

    Raises
    ------
    FormatError
        Naming the file, its frame, the node and the field.
    """
    z, nodeset = S.z, S.fm.findNodesetByFieldDomainType(S.z.Field.DOMAIN_TYPE_NODES)
    tmpl = nodeset.createNodetemplate()
    for f in fields:
        used: dict[int, object] = {}
        for e in S.elements:
            for c in range(1, f.getNumberOfComponents() + 1):
                eft = e.getElementfieldtemplate(f, c)
                if not eft.isValid():
                    continue
                for j in range(1, eft.getNumberOfLocalNodes() + 1):
                    n = e.getNode(eft, j)
                    if n.isValid():
                        used.setdefault(n.getIdentifier(), n)
        for nid in sorted(used):
            ok = tmpl.defineFieldFromNode(f, used[nid]) == z.OK
            ts = tmpl.getTimesequence(f) if ok else None
            have = set()
            if ts is not None and ts.isValid():
                have = {ts.getTime(i) for i in range(1, ts.getNumberOfTimes() + 1)}
            elif ok:
                continue          # not time-varying: one value serves every frame
            for k, (path, t) in enumerate(zip(files, file_times)):
                if t not in have:
                    raise FormatError(f"{path}: frame {k}: node {nid} is missing or does not "
                                      f"define field {f.getName()!r}, which the mesh uses "
                                      "(every file of a series must define every node)")
