"""The numba quantization (view.quantize, viewer payloads) against NumPy float64 references."""

import numpy as np
import pytest

from igavox.view.quantize import quantize, quantize_padded
from igavox.viewer.data import pack_field as payload


def _codes(v, lo, hi, bits):
    """docs/view.md's definition, in float64 NumPy."""
    L = 2 ** bits - 2
    x = (np.clip(v.astype(np.float64), lo, hi) - lo) / (hi - lo)
    with np.errstate(invalid="ignore"):
        q = np.floor(x * L + 0.5) + 1.0
    return np.where(np.isnan(v), 0, q).astype(np.int64)


def _volume():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(9, 11, 13)).astype(np.float32)
    v[rng.random(v.shape) < 0.3] = np.nan
    # values on the rounding boundaries of the 8-bit codes over [0, 1], and outside the range
    edges = ((np.arange(40) + 0.5) / 254).astype(np.float32)
    v[0, :, :] = np.nan
    v[0].flat[:40] = edges
    v[1, 0, :6] = [-1e30, 1e30, 0.0, 1.0, -0.0, np.inf]
    return v


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("rng_", [(0.0, 1.0), (-2.5, 1.7), (0.3, 0.30001)])
def test_kernel_codes_equal_the_definition(bits, rng_):
    v = _volume()
    lo, hi = rng_
    ref = _codes(v, lo, hi, bits)
    q = quantize(v, lo, hi, bits=bits)
    assert q.dtype == (np.uint8 if bits == 8 else np.uint16)
    np.testing.assert_array_equal(q, ref)
    # the float64 route (NumPy) gives the same codes for the same values
    np.testing.assert_array_equal(quantize(v.astype(np.float64), lo, hi, bits=bits), ref)
    # a float16 frame (a --dtype float16 store) takes the kernel too, with the codes of
    # its values
    h = v.astype(np.float16)
    np.testing.assert_array_equal(quantize(h, lo, hi, bits=bits), _codes(h, lo, hi, bits))
    np.testing.assert_array_equal(quantize_padded(h, lo, hi, bits=bits, pad=1)[1:-1, 1:-1, 1:-1],
                                  _codes(h, lo, hi, bits))
    p = quantize_padded(v, lo, hi, bits=bits, pad=2)
    assert p.shape == tuple(n + 4 for n in v.shape) and p.dtype == np.uint16
    np.testing.assert_array_equal(p[2:-2, 2:-2, 2:-2], ref)
    p[2:-2, 2:-2, 2:-2] = 0
    assert not p.any()


@pytest.mark.parametrize("bits", [8, 16])
def test_viewer_payload(bits):
    v = _volume()
    lo, hi = -2.0, 2.0
    q = _codes(v, lo, hi, bits)
    a = payload(v, lo, hi, bits)
    assert a.shape == (11, 13, 15, 2) and a.dtype == (np.uint8 if bits == 8 else np.float16)
    core = a[1:-1, 1:-1, 1:-1]
    inside = q > 0
    if bits == 8:
        np.testing.assert_array_equal(core[..., 0], np.where(inside, q - 1, 0))
        np.testing.assert_array_equal(core[..., 1], np.where(inside, 255, 0))
    else:
        expect = np.where(inside, (q - 1) / 65534.0, 0.0).astype(np.float16)
        np.testing.assert_array_equal(core[..., 0].view(np.uint16), expect.view(np.uint16))
        np.testing.assert_array_equal(core[..., 1], inside.astype(np.float16))
    a[1:-1, 1:-1, 1:-1] = 0
    assert not a.view(np.uint8).any(), "the one-voxel border is empty"


@pytest.mark.parametrize("level", [1, 2])
@pytest.mark.parametrize("shape", [(7, 10, 13), (8, 4, 5), (1, 1, 9)])
def test_coarse_level_kernel_equals_block_means(level, shape):
    """The uint8 coarse levels (one pass of a kernel) against a loop over the blocks:
    the rounded mean of both channels, the last blocks' missing voxels empty."""
    from igavox.viewer.payloads import coarsen
    rng = np.random.default_rng(level)
    p = np.zeros(tuple(n + 2 for n in shape) + (2,), np.uint8)
    inside = rng.random(shape) < 0.7
    p[1:-1, 1:-1, 1:-1, 0] = np.where(inside, rng.integers(0, 255, shape), 0)
    p[1:-1, 1:-1, 1:-1, 1] = np.where(inside, 255, 0)
    p[1:-1, 1:-1, 1:-1, 0][0, 0, 0] = 254
    p[1:-1, 1:-1, 1:-1, 1][0, 0, 0] = 255
    c = coarsen(p, level)
    f = 2 ** level
    m = tuple(-(-n // f) for n in shape)
    assert c.shape == tuple(n + 2 for n in m) + (2,) and c.dtype == np.uint8
    inner = p[1:-1, 1:-1, 1:-1].astype(np.int64)
    expect = np.zeros(c.shape, np.int64)
    for i in range(m[0]):
        for j in range(m[1]):
            for k in range(m[2]):
                block = inner[i * f:(i + 1) * f, j * f:(j + 1) * f, k * f:(k + 1) * f]
                expect[i + 1, j + 1, k + 1] = np.floor(block.reshape(-1, 2).sum(0) / f ** 3
                                                       + 0.5)
    np.testing.assert_array_equal(c, expect)
    # a view that is not C-contiguous takes NumPy's strided sums: the same bytes
    np.testing.assert_array_equal(coarsen(np.asfortranarray(p), level), c)
