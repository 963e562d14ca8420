"""igavox: isogeometric analysis time series to voxel frames and animated volumes."""

from .version import __version__

# before anything imports numba: one kernel cache per user, igavox and Python version
from .jit import configure_cache as _configure_cache  # noqa: E402

_configure_cache()

from .errors import FormatError, IgavoxError, ModelError  # noqa: E402
from .model import Field, Model, Patch  # noqa: E402
from . import voxelize  # noqa: E402  (a callable subpackage: igavox.voxelize(model, ...))

__all__ = ["Model", "Patch", "Field", "IgavoxError", "ModelError", "FormatError",
           "load", "save", "from_arrays", "from_geomdl", "from_splinepy", "from_pygismo",
           "from_nutils", "voxelize", "probe", "__version__"]


def load(path, **options):
    """Read a model from a file (format picked by content and extension), or build
    ``"demo:NAME"``.

    See :func:`igavox.io.load`.
    """
    from .io import load as _load
    return _load(path, **options)


def save(model, path, **options):
    """Write a model in igavox's native HDF5 format; see :func:`igavox.io.save`."""
    from .io import save as _save
    return _save(model, path, **options)


def from_arrays(**kwargs):
    """Build a model from NumPy arrays; see :func:`igavox.builder.from_arrays`."""
    from .builder import from_arrays as _from_arrays
    return _from_arrays(**kwargs)


# Adapters from other libraries (docs/adapters.md); each imports its library only
# when called, so ``import igavox`` needs none of them.
def from_geomdl(volumes, **options):
    """geomdl volumes to a Model; see :func:`igavox.io.adapters.geomdl.from_geomdl`."""
    from .io.adapters.geomdl import from_geomdl as _f
    return _f(volumes, **options)


def from_splinepy(splines, **options):
    """splinepy splines to a Model; see :func:`igavox.io.adapters.splinepy.from_splinepy`."""
    from .io.adapters.splinepy import from_splinepy as _f
    return _f(splines, **options)


def from_pygismo(multipatch, **options):
    """pygismo (G+Smo) geometries to a Model; see
    :func:`igavox.io.adapters.pygismo.from_pygismo`."""
    from .io.adapters.pygismo import from_pygismo as _f
    return _f(multipatch, **options)


def from_nutils(topology, geometry, **options):
    """A nutils spline discretisation to a Model; see
    :func:`igavox.io.adapters.nutils.from_nutils`."""
    from .io.adapters.nutils import from_nutils as _f
    return _f(topology, geometry, **options)


def probe(store, point, **options):
    """What a voxel store (and its model) holds at a point, one record per frame;
    see :func:`igavox.view.probe.probe`."""
    from .view.probe import probe as _probe
    return _probe(store, point, **options)


def __getattr__(name):
    # ``igavox.view(store)``: the view package is callable (the Jupyter viewer);
    # imported on first use so ``import igavox`` stays light
    if name == "view":
        import importlib
        return importlib.import_module(".view", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
