"""Reference values shipped in ../shared/data, parsed once for every test that needs them."""

import re
from pathlib import Path
from typing import NamedTuple


class GismoVolume(NamedTuple):
    """One row of ``gismo/VOLUMES_by_gismo.txt`` (measured by G+Smo itself)."""

    name: str        # "folder/file"
    path: Path
    patches: int
    volume: float
    folded: int      # patches whose det J changes sign at G+Smo's Gauss points


def gismo_volumes(shared: Path) -> list[GismoVolume]:
    """Every row of G+Smo's volume listing (empty when the data are absent)."""
    listing = Path(shared) / "gismo" / "VOLUMES_by_gismo.txt"
    if not listing.is_file():
        return []
    rows = []
    for line in listing.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        folder, name = line.split()[:2]
        rows.append(GismoVolume(
            name=f"{folder}/{name}", path=Path(shared) / folder / name,
            patches=int(re.search(r"patches=\s*(\d+)", line).group(1)),
            volume=float(re.search(r"volume=(\S+)", line).group(1)),
            folded=int(re.search(r"sign_change_at_gauss_pts=(\d+)", line).group(1))))
    return rows
