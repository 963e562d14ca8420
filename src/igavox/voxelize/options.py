"""What a voxelization run is asked for: its options and the stored fields they plan.

:class:`VoxelizeOptions` is every parameter (stored verbatim in the Zarr
attributes); :func:`plan_fields` resolves ``name[:quantity]`` requests into
the scalar arrays a store holds (:class:`FieldPlan`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence

from ..derived import QUANTITIES
from ..errors import IgavoxError

__all__ = ["VoxelizeOptions", "FieldPlan", "plan_fields", "default_quantity", "INTERP_MODES",
           "INTERSECT_METHODS", "PHASES"]

INTERP_MODES = ("exact", "shepard", "nearest")
INTERSECT_METHODS = ("watertight", "newton")
PHASES = ("extraction", "allocation", "intersection", "infill", "inversion", "fields")


#: the inverse-distance exponent at most: with distances of a voxel's size, larger
#: powers give weights that float64 cannot hold
MAX_SHEPARD_POWER = 32.0
#: empty voxels around the model at most
MAX_PADDING = 1024


@dataclass(frozen=True, kw_only=True)
class VoxelizeOptions:
    """Every voxelization parameter (stored verbatim in the Zarr attributes)."""

    resolution: int | None = 256
    voxel_size: float | None = None
    padding: int = 1
    ray_axis: str = "z"
    intersect: str = "watertight"
    interp: str = "exact"
    fields: tuple[str, ...] | None = None
    shepard_power: float = 2.0
    tolerance: float = 1e-6
    #: Newton stops when |x(u) - x_c| <= this times the grid's longest side
    inversion_tolerance: float = 1e-7
    max_iter: int = 12
    seed: int = 0
    store_xi: bool = False

    def __post_init__(self):
        if self.intersect not in INTERSECT_METHODS:
            raise IgavoxError(f"--intersect must be one of {', '.join(INTERSECT_METHODS)}, "
                              f"not {self.intersect!r}")
        if self.interp not in INTERP_MODES:
            raise IgavoxError(f"--interp must be one of {', '.join(INTERP_MODES)}, "
                              f"not {self.interp!r}")
        if self.resolution is None and self.voxel_size is None:
            raise IgavoxError("give a resolution (-r N) or a voxel size (--voxel-size H)")
        if self.resolution is not None and (int(self.resolution) != self.resolution
                                            or self.resolution < 1):
            raise IgavoxError(f"-r/--resolution must be a positive integer, not "
                              f"{self.resolution!r}")
        from ..grid import MAX_VOXELS_PER_AXIS
        if self.resolution is not None and self.resolution > MAX_VOXELS_PER_AXIS:
            raise IgavoxError(f"-r/--resolution {self.resolution} is more than "
                              f"{MAX_VOXELS_PER_AXIS} voxels across")
        if self.voxel_size is not None and not (0 < self.voxel_size < math.inf):
            raise IgavoxError(f"--voxel-size must be positive and finite, not "
                              f"{self.voxel_size!r}")
        if int(self.padding) != self.padding or not 0 <= self.padding <= MAX_PADDING:
            raise IgavoxError(f"--padding must be a whole number of voxels in "
                              f"0..{MAX_PADDING}, not {self.padding!r}")
        if int(self.seed) != self.seed or not 0 <= self.seed < 2**32:
            raise IgavoxError(f"--seed must be a whole number in 0..{2**32 - 1}, not "
                              f"{self.seed!r}")
        if self.ray_axis not in ("x", "y", "z"):
            raise IgavoxError(f"--ray-axis must be x, y or z, not {self.ray_axis!r}")
        if not 0 < self.tolerance < 0.1:
            raise IgavoxError(f"--tolerance must be in (0, 0.1) (relative to the model "
                              f"size), not {self.tolerance!r}")
        if not 0 < self.inversion_tolerance < 0.1:
            raise IgavoxError(f"inversion_tolerance must be in (0, 0.1), not "
                              f"{self.inversion_tolerance!r}")
        if not 0 < self.shepard_power <= MAX_SHEPARD_POWER:
            # beyond it the inverse-distance weights under- and overflow float64
            raise IgavoxError(f"--shepard-power must be in (0, {MAX_SHEPARD_POWER:g}], not "
                              f"{self.shepard_power!r}")
        if int(self.max_iter) != self.max_iter or not 1 <= self.max_iter <= 100:
            raise IgavoxError(f"max_iter must be 1..100, not {self.max_iter!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fields"] = None if self.fields is None else list(self.fields)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "VoxelizeOptions":
        d = dict(d)
        if d.get("fields") is not None:
            d["fields"] = tuple(d["fields"])
        return cls(**d)


@dataclass(frozen=True, kw_only=True)
class FieldPlan:
    """One stored scalar array: a model field and a derived quantity."""

    name: str
    source: str
    quantity: str
    kind: str
    location: str
    units: str


def default_quantity(kind: str) -> str:
    return {"scalar": "value", "vector": "magnitude", "tensor": "von_mises"}[kind]


def plan_fields(model, specs: Sequence[str] | None) -> list[FieldPlan]:
    """Resolve ``name[:quantity]`` specs (all fields with defaults when ``None``)."""
    if specs is None:
        specs = list(model.fields)
    plans = []
    for spec in specs:
        name, _, q = spec.partition(":")
        if name not in model.fields:
            raise IgavoxError(f"no field {name!r}; the model has "
                              f"{', '.join(model.fields) if model.fields else 'no fields'}")
        f = model.fields[name]
        q = q or default_quantity(f.kind)
        if q not in QUANTITIES[f.kind]:
            raise IgavoxError(f"field {name!r} ({f.kind}): no quantity {q!r}; choose one of "
                              f"{', '.join(QUANTITIES[f.kind])}")
        out = name if q == "value" else f"{name}_{q}"
        plans.append(FieldPlan(name=out, source=name, quantity=q, kind=f.kind,
                               location=f.location, units=f.units))
    names = [p.name for p in plans]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise IgavoxError(f"--field: {twice[0]!r} is requested twice; give each field once")
    return plans
