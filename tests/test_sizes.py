"""Sizes in bytes as users write them (igavox.sizes) and the options that take one."""

import pytest

from igavox.cli import main
from igavox.errors import IgavoxError
from igavox.sizes import format_size, parse_size


@pytest.mark.parametrize("text,want", [
    ("2G", 2 * 10 ** 9), ("2GB", 2 * 10 ** 9), ("2gb", 2 * 10 ** 9), ("2GiB", 2 * 2 ** 30),
    ("2Gi", 2 * 2 ** 30), ("2 GiB", 2 * 2 ** 30), ("500MB", 500 * 10 ** 6),
    ("512M", 512 * 10 ** 6), ("512MiB", 512 * 2 ** 20), ("1.5GiB", 3 * 2 ** 29),
    ("64k", 64000), ("64KiB", 65536), ("4000000", 4000000), ("4e9", 4 * 10 ** 9),
    (" 3TB ", 3 * 10 ** 12), ("1TiB", 2 ** 40), ("100B", 100), (".5G", 5 * 10 ** 8),
    (7, 7)])
def test_sizes_as_users_write_them(text, want):
    assert parse_size(text) == want


@pytest.mark.parametrize("text", ["", "G", "abc", "2X", "2 G iB", "-1G", "2GiBB", "1e999G",
                                  "nan", "inf", "2,5G", "0x10", None, 1.5])
def test_garbage_is_one_clear_error(text):
    with pytest.raises(IgavoxError) as e:
        parse_size(text, option="--memory-limit")
    msg = str(e.value)
    assert msg.startswith(f"--memory-limit {text!r}: ") and "\n" not in msg


def test_below_the_minimum_is_named():
    with pytest.raises(IgavoxError, match=r"'10k': 9.766 KiB is below the least 976.6 KiB"):
        parse_size("10k", minimum=10 ** 6)


def test_format_size():
    assert [format_size(n) for n in (0, 1023, 1024, 3 * 2 ** 29, 2 ** 40)] == [
        "0 B", "1023 B", "1 KiB", "1.5 GiB", "1 TiB"]


@pytest.mark.parametrize("limit", ["300MiB", "300MB", "2GiB", "400000000"])
def test_voxelize_memory_limit_takes_every_spelling(tmp_path, capsys, limit):
    out = str(tmp_path / "b.zarr")
    assert main(["voxelize", "demo:cube", "-r", "6", "--frames", "0:2", "-o", out, "--quiet",
                 "--mode", "batch", "--memory-limit", limit]) == 0


def test_voxelize_memory_limit_garbage_is_one_line(tmp_path, capsys):
    out = str(tmp_path / "g.zarr")
    assert main(["voxelize", "demo:cube", "-r", "6", "-o", out, "--quiet", "--mode", "batch",
                 "--memory-limit", "lots"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--memory-limit 'lots': not a size" in err
