"""The store's float32 -> float16 cast and frame statistics against NumPy."""

import numpy as np
import pytest

from igavox.store.cast import cast_with_stats


def test_float16_bits_match_numpy_on_every_class_of_input():
    rng = np.random.default_rng(0)
    # random bit patterns (NaNs with payloads, infinities, subnormals, overflow) ...
    bits = rng.integers(0, 2 ** 32, 2_000_000, dtype=np.uint64).astype(np.uint32)
    # ... and dense sweeps over the exponents where float16 rounds, underflows and
    # overflows, with exact round-half-even ties
    e = np.arange(95, 146, dtype=np.uint32)
    m = rng.integers(0, 2 ** 23, 4000).astype(np.uint32)
    sweep = ((e[:, None] << 23) | m[None, :]).ravel()
    ties = (sweep & ~np.uint32(0x1FFF)) | np.uint32(0x1000)
    bits = np.concatenate([bits, sweep, sweep | np.uint32(0x80000000), ties])
    x = bits.view(np.float32)
    with np.errstate(all="ignore"):
        want = x.astype(np.float16).view(np.uint16)
    got, _ = cast_with_stats(x, "float16")
    assert got.dtype == np.float16
    np.testing.assert_array_equal(got.view(np.uint16), want)


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_stats_are_nan_aware_min_max_count(dtype):
    rng = np.random.default_rng(1)
    v = rng.normal(size=(7, 50, 333)).astype(np.float32) * 100
    v[rng.random(v.shape) < 0.5] = np.nan
    out, st = cast_with_stats(v, dtype)
    assert out.shape == v.shape and out.dtype == np.dtype(dtype)
    assert st["count"] == np.count_nonzero(~np.isnan(v))
    assert st["min"] == np.nanmin(v) and st["max"] == np.nanmax(v)
    assert not st["inf"] and not st["overflow"]
    empty = np.full(10, np.nan, np.float32)
    assert cast_with_stats(empty, dtype)[1]["count"] == 0


def test_inf_and_float16_overflow_are_reported():
    v = np.array([1.0, np.nan, 7e4], np.float32)
    st = cast_with_stats(v, "float16")[1]
    assert st["overflow"] and not st["inf"]
    assert not cast_with_stats(v, "float32")[1]["overflow"]
    st = cast_with_stats(np.array([1.0, -np.inf], np.float32), "float16")[1]
    assert st["inf"] and not st["overflow"]
