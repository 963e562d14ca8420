"""The command line: reports, JSON, conversion, and one-line errors with exit code 2."""

import json
import os
import subprocess
import sys

import pytest

from igavox.cli import main


def test_info_text_and_json(shared_data, capsys):
    f = str(shared_data / "gismo/hist2014/water_passage_3p.xml")
    assert main(["info", f]) == 0
    out = capsys.readouterr().out
    assert "patches        3" in out and "FOLDED" in out and "patches 1" in out
    assert main(["info", f, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_patches"] == 3 and d["folded_patches"] == [1]
    assert d["n_elements"] == 30 and d["n_faces"] == 102


def test_info_several_models(shared_data, capsys):
    a = str(shared_data / "gismo/hist2014/cube.xml")
    b = str(shared_data / "gismo/hist2014/camembert.xml")
    assert main(["info", a, b, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [x["volumes"][0] for x in d] == pytest.approx([1.0, 2.3561944902], rel=1e-9)


def test_convert_round_trip(shared_data, tmp_path, capsys):
    src = str(shared_data / "gismo/hist2014/horseshoe.xml")
    out = str(tmp_path / "h.igv")
    assert main(["convert", src, "-o", out]) == 0
    capsys.readouterr()
    assert main(["info", src, "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["info", out, "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["volumes"] == b["volumes"] and a["bounding_box"] == b["bounding_box"]


def test_series_of_gismo_files(shared_data, tmp_path, capsys):
    from igavox.io import gismo
    m = gismo.read(str(shared_data / "gismo/hist2014/cube.xml"))
    for t in range(3):
        frame = m.control_points(0) * (1 + 0.5 * t)
        gismo.write(type(m)(patches=m.patches, control_points=frame[None]),
                    str(tmp_path / f"step_{t}.xml"))
    assert main(["info", str(tmp_path / "step_*.xml"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_frames"] == 3
    assert d["volumes"] == pytest.approx([1.0, 1.5 ** 3, 8.0], rel=1e-13)


@pytest.mark.parametrize("content, message", [
    ("<xml><Geometry type='TensorBSpline3'>", "not well-formed XML"),
    ("hello", "unrecognized model format"),
])
def test_bad_files_one_line_exit_2(tmp_path, content, message):
    p = tmp_path / "bad.xml"
    p.write_text(content)
    r = subprocess.run([sys.executable, "-m", "igavox", "info", str(p)], capture_output=True,
                       text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(p) in lines[0] and (message in lines[0] or
                                                        "not well-formed" in lines[0])


def test_missing_file_and_bad_model(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.xml")]) == 2
    err = capsys.readouterr().err
    assert "nope.xml: no such file" in err and err.count("\n") == 1
    # a model whose knot vector decreases: named file, patch, problem
    bad = tmp_path / "knots.xml"
    bad.write_text("""<xml><Geometry type="TensorBSpline3"><Basis type="TensorBSplineBasis3">
<Basis type="BSplineBasis" index="0"><KnotVector degree="1">0 0 1 1</KnotVector></Basis>
<Basis type="BSplineBasis" index="1"><KnotVector degree="1">0 0 1 0.5</KnotVector></Basis>
<Basis type="BSplineBasis" index="2"><KnotVector degree="1">0 0 1 1</KnotVector></Basis>
</Basis><coefs geoDim="3">""" + " ".join(["0"] * 24) + "</coefs></Geometry></xml>")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "patch 0" in err and "knot vector in v" in err


def test_unknown_demo_and_option_errors(capsys):
    with pytest.raises(SystemExit) as e:
        main(["demo", "nonsense"])
    assert e.value.code == 2
    assert main(["info", "demo:nonsense"]) == 2
    assert "unknown demo" in capsys.readouterr().err


def test_a_stop_inside_zarrs_sync_wrapper_is_one_line():
    """A Ctrl-C that lands while zarr's synchronous call holds a coroutine it made but
    did not await yet: the one line, no "coroutine ... was never awaited" warning (in a
    child process: the warning is Python's own, printed as the process ends)."""
    import subprocess
    import sys
    code = """if True:
        import sys
        import igavox.cli.info as info
        from igavox.cli import main
        async def pending():
            pass
        def stopped(args):
            coro = pending()             # dropped unawaited, as zarr's is
            raise KeyboardInterrupt
        info.run = stopped
        sys.exit(main(["info", "demo:cube"]))
    """
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 130
    assert r.stderr.strip().splitlines() == ["igavox info: interrupted"], r.stderr


@pytest.mark.parametrize("stop, code, line", [
    ("Terminated", 143, "igavox info: terminated (SIGTERM)"),
    ("KeyboardInterrupt", 130, "igavox info: interrupted")])
def test_a_stop_inside_a_finalizer_still_stops_the_command(stop, code, line):
    """A SIGTERM or Ctrl-C that lands in a finalizer (h5py closing a file as an
    export ends), where Python can only drop it: the command stops all the same,
    with its one line, and no "Exception ignored" traceback."""
    import subprocess
    import sys
    script = f"""if True:
        import signal, sys, time
        import igavox.cli.info as info
        from igavox.cli import main, Terminated
        # Ctrl-C as in a terminal: a test command run in the background starts its
        # processes with SIGINT ignored
        signal.signal(signal.SIGINT, signal.default_int_handler)
        class Closing:
            def __del__(self):
                raise {stop}()
        def run(args):
            Closing()                    # collected at once: the stop lands in __del__
            time.sleep(30)               # the command would go on without it
            print("went on")
        info.run = run
        sys.exit(main(["info", "demo:cube"]))
    """
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == code, r.stderr
    assert "went on" not in r.stdout
    assert r.stderr.strip().splitlines() == [line], r.stderr


def test_a_stop_while_zarr_waits_on_its_event_loop_is_one_line(tmp_path):
    """Ctrl-C while the main thread waits for a zarr read on zarr's event-loop thread
    leaves that read's tasks pending; when Python collects them at exit, asyncio logs
    "Task was destroyed but it is pending!" with their coroutines.  The stop is still
    one line, its exit code 130, and the same command then completes."""
    store = str(tmp_path / "s.zarr")
    assert main(["voxelize", "demo:cube", "-r", "16", "-o", store, "--quiet"]) == 0
    out = str(tmp_path / "e.vtkhdf")
    argv = ["export", store, "--format", "vtkhdf", "-o", out, "--quiet"]
    script = f"""if True:
        import asyncio, signal, sys, threading
        signal.signal(signal.SIGINT, signal.default_int_handler)   # as in a terminal
        from igavox.cli import main
        import zarr.core.sync as zsync
        real_sync, calls = zsync.sync, [0]
        def sync(coro, *args, **kwargs):
            calls[0] += 1
            if calls[0] == 3:
                inner = coro
                async def stopped_in_flight():
                    # the signal comes while the read runs on zarr's loop
                    signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
                    await asyncio.sleep(0.05)
                    return await inner
                coro = stopped_in_flight()
            return real_sync(coro, *args, **kwargs)
        for name, module in list(sys.modules.items()):
            if name.startswith("zarr") and getattr(module, "sync", None) is real_sync:
                module.sync = sync
        code = main({argv!r})
        print("reads", calls[0])
        sys.exit(code)
    """
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 130, r.stderr
    assert r.stdout.split() == ["reads", "3"], r.stdout
    assert r.stderr.strip().splitlines() == [
        "igavox export: interrupted; finished frames are kept, run the same command again "
        "to resume"], r.stderr
    assert main(argv) == 0
    assert os.path.isfile(out)


@pytest.mark.parametrize("sig, code, line", [
    ("SIGTERM", 143, "igavox info: terminated (SIGTERM)"),
    ("SIGINT", 130, "igavox info: interrupted")])
def test_more_stops_after_the_first_change_nothing(sig, code, line):
    """Ctrl-C pressed again and again (or SIGTERMs in a row): once the command reports
    its stop, and after it has ended, the further ones change nothing: the same one
    line and exit code, no traceback."""
    import subprocess
    import sys
    script = f"""if True:
        import os, signal, sys, time
        signal.signal(signal.SIGINT, signal.default_int_handler)   # as in a terminal
        import igavox.cli as cli
        import igavox.cli.info as info
        def run(args):
            raise cli._stop_for(signal.{sig})
        info.run = run
        say = cli._say
        def say_then_more(text):
            say(text)
            for _ in range(3):             # more of the same while the line is reported
                os.kill(os.getpid(), signal.{sig})
                time.sleep(0.02)
        cli._say = say_then_more
        real_exit = os._exit
        def exit_after_more(status):
            os.kill(os.getpid(), signal.{sig})   # and one as the process ends
            time.sleep(0.02)
            real_exit(status)
        os._exit = exit_after_more
        sys.argv = ["igavox", "info", "demo:cube"]
        cli._entry()
    """
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == code, r.stderr
    assert r.stderr.strip().splitlines() == [line], r.stderr
