"""The one ``--frames`` parser of every command, against Python's own slices."""

import pytest

from igavox.cli import main
from igavox.errors import IgavoxError
from igavox.selection import parse_frames


@pytest.mark.parametrize("spec", [":", "0:8", "2:", ":5", "::3", "1:7:2", "-3:", ":-2", "-5:-1:2"])
def test_slices_select_what_python_selects(spec):
    vals = [int(p) if p else None for p in spec.split(":")]
    assert parse_frames(spec, 8) == list(range(8))[slice(*vals)]


def test_one_index_and_everything():
    assert parse_frames("3", 8) == [3]
    assert parse_frames("-1", 8) == [7]
    assert parse_frames(None, 4) == parse_frames("", 4) == [0, 1, 2, 3]


@pytest.mark.parametrize("spec, message", [
    ("0:100", "stop 100 is past the model's 8 frames"),
    ("-9:", "start -9 is past the model's 8 frames"),
    ("::-1", "the step must be positive"),
    ("::0", "the step must be positive"),
    ("a:b", "expected START:STOP:STEP"),
    ("1:2:3:4", "expected START:STOP:STEP"),
    ("5:2", "selects no frame of the model's 8"),
    ("8", "past the model's 8 frames"),
])
def test_bad_selections_are_refused_naming_the_spec(spec, message):
    with pytest.raises(IgavoxError) as exc:
        parse_frames(spec, 8)
    assert f"--frames {spec!r}" in str(exc.value) and message in str(exc.value)


def test_a_store_command_names_the_store_s_frames(tmp_path, capsys):
    store = str(tmp_path / "c.zarr")
    assert main(["voxelize", "demo:cube", "-r", "6", "--frames", "0:2", "-o", store,
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["export", store, "--format", "raw", "--frames", "0:5",
                 "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "stop 5 is past the store's 2 frames" in err and "Traceback" not in err
    assert not any(p.name.startswith("r") for p in tmp_path.iterdir())


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=400, deadline=None)
@given(spec=st.one_of(st.text(alphabet="0123456789-: +_x", max_size=12),
                      st.builds(lambda a, b, c: f"{a}:{b}:{c}",
                                *[st.one_of(st.just(""), st.integers(-60, 60))] * 3)),
       n=st.integers(1, 50))
def test_any_text_selects_what_python_selects_or_is_refused(spec, n):
    try:
        got = parse_frames(spec, n)
    except IgavoxError as exc:
        assert f"--frames {spec!r}" in str(exc)
        return
    assert got and got == sorted(set(got)) and 0 <= got[0] and got[-1] < n
    parts = [int(p) if p.strip() else None for p in spec.split(":")]
    if spec == "":
        assert got == list(range(n))
    elif len(parts) == 1:
        i = parts[0]
        assert got == [list(range(n))[i]]
    else:
        assert got == list(range(n))[slice(*parts)]
        assert len(parts) < 3 or parts[2] is None or parts[2] > 0
