"""The offline renderer's isosurface and threshold views against analytic truth."""

import numpy as np
import pytest

from igavox.errors import IgavoxError
from igavox.grid import VoxelGrid
from igavox.render import raycast
from igavox.view import ViewSpec, transfer_function

N = 40                   # voxels per side of the unit cube


def _grid():
    return VoxelGrid(origin=(0.0, 0.0, 0.0), spacing=1.0 / N, shape=(N, N, N))


def _distance(c=(0.5, 0.5, 0.5)):
    """r = |x - c| at the voxel centres, (Z, Y, X) float32 (finite everywhere)."""
    g = (np.arange(N) + 0.5) / N
    z, y, x = np.meshgrid(g, g, g, indexing="ij")
    return np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2).astype(np.float32)


def _ortho(**more):
    return ViewSpec.from_dict({
        "camera": {"projection": "orthographic", "position": [0.5, 0.5, 3.0],
                   "focal_point": [0.5, 0.5, 0.5], "up": "y", "ortho_scale": 0.5},
        "colormap": "gray", "range": [0.0, 1.0], "density": 1.0, **more})


@pytest.mark.parametrize("radius", [0.2, 0.33])
def test_iso_of_the_distance_is_a_sphere_of_that_radius(radius):
    """r = |x - c| with iso value R: the silhouette is a disc of radius R / pixel size,
    and the headlight makes it brightest at its centre (normal along the view)."""
    W = H = 80
    spec = _ortho(mode="iso", iso={"value": radius}, step=0.5)
    img = raycast(spec, _grid(), field=_distance(), size=(W, H))
    A = img[..., 3]
    px = (np.arange(W) + 0.5) / W                    # pixel centres, world x and y
    X, Y = np.meshgrid(px, px[::-1])
    rho = np.hypot(X - 0.5, Y - 0.5)
    h = 1.0 / W                                       # pixel size in world units
    assert np.all(A[rho < radius - 1.5 * h] == 1.0)
    assert np.all(A[rho > radius + 1.5 * h] == 0.0)
    # the disc's area gives its radius to a fraction of a pixel
    r_px = np.sqrt((A > 0.5).sum() / np.pi)
    assert abs(r_px - radius * W) < 0.6, (r_px, radius * W)
    # Lambert with a headlight: grey = ambient + diffuse |n.l| + specular |n.l|^16,
    # n.l = sqrt(1 - (rho / R)^2) on a sphere
    inner = rho < 0.8 * radius
    c = np.sqrt(1 - (rho[inner] / radius) ** 2)
    # the colour: "gray" at x = R over the range [0, 1], i.e. R
    grey = np.minimum(radius * (0.35 + 0.65 * c) + 0.2 * c ** 16, 1.0)
    np.testing.assert_allclose(img[..., 0][inner], grey, atol=0.03)


def test_iso_in_perspective_is_the_sphere_seen_from_a_point():
    """A perspective camera at distance D from the centre sees the sphere of radius R
    under the half angle asin(R / D): the disc's radius in pixels follows."""
    W = H = 64
    D, R, fov = 2.5, 0.3, 30.0
    spec = ViewSpec.from_dict({
        "camera": {"position": [0.5, 0.5, 0.5 + D], "focal_point": [0.5, 0.5, 0.5],
                   "up": "y", "fov": fov}, "mode": "iso", "iso": {"value": R},
        "range": [0.0, 1.0], "density": 1.0, "step": 0.5})
    A = raycast(spec, _grid(), field=_distance(), size=(W, H))[..., 3]
    r_px = np.sqrt((A > 0.5).sum() / np.pi)
    expect = np.tan(np.arcsin(R / D)) / np.tan(np.radians(fov / 2)) * H / 2
    assert abs(r_px - expect) < 0.6, (r_px, expect)


def test_iso_opacity_and_planes():
    """A half-opaque surface shows the far side through; a clip plane cuts the sphere."""
    W = H = 64
    full = raycast(_ortho(mode="iso", iso={"value": 0.3}), _grid(), field=_distance(),
                   size=(W, H))
    half = raycast(_ortho(mode="iso", iso={"value": 0.3, "opacity": 0.5}), _grid(),
                   field=_distance(), size=(W, H))
    centre = (H // 2, W // 2)
    assert full[centre][3] == 1.0
    assert half[centre][3] == pytest.approx(0.75, abs=1e-9)   # two crossings of 0.5 each
    clipped = raycast(_ortho(mode="iso", iso={"value": 0.3},
                             planes=[{"normal": "x", "point": [0.5, 0.5, 0.5]}]), _grid(),
                      field=_distance(), size=(W, H))
    assert clipped[centre[0], W // 4, 3] == 0.0 and clipped[centre[0], 3 * W // 4, 3] == 1.0


def test_threshold_draws_only_the_band():
    """A band of the distance field seen orthographically: opacity only where a ray
    meets values inside the band (a shell), and the table's rows outside are zero."""
    spec = _ortho(opacity="flat", threshold=[0.2, 0.3], density=0.5)
    t = transfer_function(spec)
    v = np.linspace(0, 1, 256)
    assert np.all(t.table[(v < 0.2) | (v > 0.3), 3] == 0)
    assert np.all(t.table[(v >= 0.2) & (v <= 0.3), 3] > 0)
    W = H = 64
    img = raycast(spec, _grid(), field=_distance(), size=(W, H))
    px = (np.arange(W) + 0.5) / W
    X, Y = np.meshgrid(px, px[::-1])
    rho = np.hypot(X - 0.5, Y - 0.5)
    assert np.all(img[..., 3][rho > 0.3 + 2 / N] == 0)
    assert np.all(img[..., 3][rho < 0.28] > 0.3)
    # through the hole of the shell (rho < 0.2) a ray crosses the band twice, with
    # chord 2 (sqrt(0.3^2 - rho^2) - sqrt(0.2^2 - rho^2)) each time
    rho0 = rho[W // 2, W // 2]
    chord = 2 * (np.sqrt(0.09 - rho0 ** 2) - np.sqrt(0.04 - rho0 ** 2)) * N
    np.testing.assert_allclose(img[W // 2, W // 2, 3], 1 - np.exp(-0.5 * chord), atol=0.1)


def test_threshold_and_iso_are_checked():
    with pytest.raises(IgavoxError, match="threshold"):
        ViewSpec.from_dict({"threshold": [1.0, 0.0]})
    with pytest.raises(IgavoxError, match="iso.opacity"):
        ViewSpec.from_dict({"iso": {"opacity": 2}})
    with pytest.raises(IgavoxError, match="mode"):
        ViewSpec.from_dict({"mode": "surface"})
    s = ViewSpec.from_dict({"mode": "iso", "iso": {"value": 3}, "threshold": [0, 1]})
    assert ViewSpec.from_dict(s.to_dict()) == s


def test_iso_coloured_by_another_field_shows_its_value_at_the_surface():
    """The sphere r = R coloured by the linear field x over [0, 1] with "gray": the
    grey at each pixel is x of the surface point seen there (the pixel's x, to a
    voxel), shaded by the same headlight."""
    W = H = 64
    R = 0.3
    g = (np.arange(N) + 0.5) / N
    z, y, x = np.meshgrid(g, g, g, indexing="ij")
    spec = _ortho(mode="iso", iso={"value": R, "color_field": "x", "color_range": [0.0, 1.0]},
                  shading={"ambient": 1.0, "diffuse": 0.0, "specular": 0.0})
    img = raycast(spec, _grid(), field=_distance(), color=x.astype(np.float32), size=(W, H))
    px = (np.arange(W) + 0.5) / W
    X, Y = np.meshgrid(px, px[::-1])
    inner = np.hypot(X - 0.5, Y - 0.5) < R - 2 / W
    np.testing.assert_allclose(img[..., 0][inner], X[inner], atol=1.5 / N)
    with pytest.raises(IgavoxError, match="color_range"):
        raycast(_ortho(mode="iso", iso={"color_field": "x"}), _grid(), field=_distance(),
                color=x.astype(np.float32), size=(8, 8))
