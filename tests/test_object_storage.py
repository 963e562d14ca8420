"""Stores on object storage (S3 through moto's real S3 API server) and over plain HTTP.

The S3 stores are compared with stores the same commands write to local
disk: chunks bit for bit, records but for their timings.  A kill -9 mid-run
leaves only complete frames and the rerun completes the same store; the
writer lock object refuses a second writer, is taken over once stale, and a
writer that lost it commits nothing; a failed PUT of a chunk leaves its
frame not done.  A store served by a plain ``http.server`` is read by
``check``, ``probe`` and ``export`` and refuses writes.
"""

from __future__ import annotations

import functools
import http.server
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest

from _cli import igavox_command, one_line
from _stores import store_arrays

moto_server = pytest.importorskip(
    "moto.server", reason="needs moto[server] (the test extra) for an S3 API server")
s3fs = pytest.importorskip("s3fs", reason="needs s3fs (the remote and test extras)")

from igavox.store import VoxelStore, fsio  # noqa: E402
from igavox.store.remote_lock import RemoteLock, lock_url  # noqa: E402
from igavox.errors import IgavoxError  # noqa: E402

BUCKET = "igavox-test"
#: the demo run every comparison uses: small, several patches, 8 frames
RUN = ["demo:heart", "-r", "24", "--frames", "0:8", "--quiet"]
#: credentials of the test server only: no request may reach real AWS
FAKE_AWS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
            "AWS_SESSION_TOKEN": "testing", "AWS_DEFAULT_REGION": "us-east-1",
            "AWS_CONFIG_FILE": os.devnull, "AWS_SHARED_CREDENTIALS_FILE": os.devnull}


@pytest.fixture(scope="module")
def s3():
    """``(endpoint URL, s3fs file system)`` of a moto S3 server with one bucket."""
    logging.getLogger("werkzeug").setLevel(logging.WARNING)   # a line per request
    old = {k: os.environ.get(k) for k in FAKE_AWS}
    os.environ.update(FAKE_AWS)
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    fs = s3fs.S3FileSystem(endpoint_url=endpoint, use_listings_cache=False,
                           skip_instance_cache=True)
    fs.mkdir(BUCKET)
    try:
        yield endpoint, fs
    finally:
        server.stop()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def remote_env(s3, monkeypatch):
    """This process reads and writes the test server (as ``--storage-option`` does)."""
    monkeypatch.setenv(fsio.OPTIONS_ENV, json.dumps({"endpoint_url": s3[0]}))
    return s3


def _igavox(endpoint, *args, timeout=300, **kw):
    opt = [] if endpoint is None else ["--storage-option", f"endpoint_url={endpoint}"]
    return subprocess.run(igavox_command(*opt, *args), capture_output=True, text=True,
                          timeout=timeout, **kw)


@pytest.fixture(scope="module")
def local_ref(tmp_path_factory):
    """The demo run written to local disk: what every S3 store must equal."""
    out = str(tmp_path_factory.mktemp("local") / "ref.zarr")
    r = _igavox(None, "voxelize", *RUN, "-o", out)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def s3_store(s3, local_ref):
    """The same run written to ``s3://BUCKET/ref.zarr``."""
    url = f"s3://{BUCKET}/ref.zarr"
    r = _igavox(s3[0], "voxelize", *RUN, "-o", url)
    assert r.returncode == 0, r.stderr
    return url


def _objects_s3(fs, url) -> dict[str, bytes]:
    base = url[len("s3://"):]
    return {f[len(base) + 1:]: fs.cat_file(f) for f in fs.find(base)}


def _objects_local(path) -> dict[str, bytes]:
    out = {}
    for d, _, files in os.walk(path):
        for f in files:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, path).replace(os.sep, "/")] = fh.read()
    return out


def _untimed(meta):
    """The records without their timings (which no two runs share)."""
    meta = json.loads(json.dumps(meta))
    meta.pop("timings", None)
    meta.pop("records", None)                   # the stamp: a digest of the timings too
    for r in meta.get("frames") or ():
        if r is not None:
            r.pop("timings", None)
    return meta


def assert_same_store(fs, endpoint, url, local):
    """Every chunk object bit-identical, every array's metadata identical, the records
    identical but for timings, no lock left behind."""
    import zarr
    remote, here = _objects_s3(fs, url), _objects_local(local)
    lock_files = {"igavox/lock", "igavox/lock.owner"}
    assert "igavox/lock" not in remote          # released at the end of the run
    assert set(remote) == set(here) - lock_files
    meta_files = {"zarr.json", "igavox/zarr.json"}
    differ = [k for k in remote if remote[k] != here[k] and k not in meta_files]
    assert not differ
    arrays, meta = store_arrays(zarr.storage.FsspecStore.from_url(
        url, storage_options={"endpoint_url": endpoint}, read_only=True))
    arrays0, meta0 = store_arrays(local)
    assert set(arrays) == set(arrays0)
    for name in arrays0:
        np.testing.assert_array_equal(arrays[name], arrays0[name], err_msg=name)
    assert _untimed(meta) == _untimed(meta0)


def test_voxelize_to_s3_writes_the_local_store_bit_for_bit(s3, local_ref, s3_store):
    assert_same_store(s3[1], s3[0], s3_store, local_ref)
    r = _igavox(s3[0], "check", "--deep", s3_store)
    assert r.returncode == 0 and "all sound (8 of 8 frames done" in r.stdout, r.stderr
    again = _igavox(s3[0], "voxelize", *RUN, "-o", s3_store)
    assert again.returncode == 0 and "8 already written, 0 now" in again.stdout


def test_aws_endpoint_variable_reaches_the_store_without_options(s3, s3_store):
    r = _igavox(None, "check", s3_store, env={**os.environ, "AWS_ENDPOINT_URL": s3[0]})
    assert r.returncode == 0 and "all sound" in r.stdout, r.stderr


def test_dask_workers_write_the_same_store_to_s3(s3, local_ref):
    pytest.importorskip("dask.distributed", reason="needs dask[distributed] (test extra)")
    url = f"s3://{BUCKET}/dask.zarr"
    r = _igavox(s3[0], "voxelize", *RUN, "-o", url, "--dask", "local:2")
    assert r.returncode == 0, r.stderr
    assert_same_store(s3[1], s3[0], url, local_ref)


def _done_frames(fs, url) -> int:
    try:
        rec = json.loads(fs.cat_file(url[len("s3://"):] + "/igavox/zarr.json"))
    except FileNotFoundError:
        return 0
    return sum(r is not None for r in rec["attributes"]["frames"])


def test_kill9_mid_run_on_s3_keeps_complete_frames_and_resumes(s3, local_ref, remote_env):
    endpoint, fs = s3
    url = f"s3://{BUCKET}/killed.zarr"
    p = subprocess.Popen(igavox_command("--storage-option", f"endpoint_url={endpoint}",
                                        "voxelize", *RUN, "-o", url),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while time.time() < deadline and p.poll() is None and _done_frames(fs, url) < 1:
        time.sleep(0.02)
    assert p.poll() is None, "the run ended before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=60)
    done = _done_frames(fs, url)
    assert 1 <= done < 8
    # every frame the records call done has all its chunks, with their digests
    store = VoxelStore.open(url)
    for i in np.flatnonzero(store.done_frames()):
        store.read_frame(int(i))
    assert fs.exists(lock_url(url)[len("s3://"):])       # the killed writer's lock stays
    r = _igavox(endpoint, "voxelize", *RUN, "-o", url)    # its pid is gone: taken over
    assert r.returncode == 0, r.stderr
    assert f"{done} already written, {8 - done} now" in r.stdout
    assert_same_store(fs, endpoint, url, local_ref)


def test_check_finds_and_repairs_a_damaged_chunk_on_s3(s3, remote_env):
    endpoint, fs = s3
    url = f"s3://{BUCKET}/damaged.zarr"
    assert _igavox(endpoint, "voxelize", "demo:cube", "-r", "16", "--frames", "0:3",
                   "--quiet", "-o", url).returncode == 0
    key = f"{BUCKET}/damaged.zarr/fields/height/c/1/0/0/0"
    data = bytearray(fs.cat_file(key))
    data[len(data) // 2] ^= 0xFF
    fs.pipe_file(key, bytes(data))
    r = _igavox(endpoint, "check", url)
    assert r.returncode == 1 and "fields/height" in r.stdout and "frame 1" in r.stdout, \
        r.stdout + r.stderr
    r = _igavox(endpoint, "check", "--repair", url)
    assert list(VoxelStore.open(url).pending()) == [1], r.stdout + r.stderr
    assert _igavox(endpoint, "voxelize", "demo:cube", "-r", "16", "--frames", "0:3",
                   "--quiet", "-o", url).returncode == 0
    assert _igavox(endpoint, "check", url).returncode == 0


def test_probe_export_and_render_read_s3_as_local(s3, local_ref, s3_store, tmp_path):
    endpoint = s3[0]
    at = ["--at", "40,40,40", "--json"]
    a, b = _igavox(endpoint, "probe", s3_store, *at), _igavox(None, "probe", local_ref, *at)
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    assert json.loads(a.stdout) == json.loads(b.stdout)
    for src, name in ((s3_store, "s3"), (local_ref, "local")):
        r = _igavox(endpoint, "export", "--format", "raw", src, "-o", str(tmp_path / name),
                    "--quiet")
        assert r.returncode == 0, r.stderr
    for suffix in (".labels.raw", ".strain_von_mises.raw"):
        assert ((tmp_path / f"s3{suffix}").read_bytes()
                == (tmp_path / f"local{suffix}").read_bytes())
    header = json.loads((tmp_path / "s3.json").read_text())
    assert header["store"] == s3_store


def _get(url) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=60) as resp:
            return resp.status, resp.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_viewer_serves_frames_of_an_s3_store(remote_env, local_ref, s3_store):
    from igavox.viewer.server import ViewerServer
    with ViewerServer(s3_store, warm=False) as remote, \
            ViewerServer(local_ref, warm=False) as here:
        for path in ("/api/frame?t=3&field=strain_von_mises", "/api/labels?t=5",
                     "/store/fields/strain_von_mises/c/2/0/0/0"):
            (sa, a), (sb, b) = _get(remote.url.rstrip("/") + path), \
                _get(here.url.rstrip("/") + path)
            assert sa == sb == 200 and a == b, path
        status, body = _get(remote.url.rstrip("/") + "/api/meta")
        assert status == 200 and json.loads(body)["n_frames"] == 8
        assert _get(remote.url.rstrip("/") + "/store/igavox/lock")[0] == 404
        assert _get(here.url.rstrip("/") + "/store/igavox/lock.owner")[0] == 404


@pytest.fixture
def http_server(local_ref):
    """A plain HTTP server (no S3, no listing needed) of the local store's folder."""
    folder = os.path.dirname(local_ref)
    handler = functools.partial(_QuietHandler, directory=folder)
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}/{os.path.basename(local_ref)}"
    finally:
        srv.shutdown()
        srv.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def list_directory(self, path):       # a static host lists nothing
        self.send_error(404)

    def log_message(self, *args):
        pass


def test_http_store_is_read_by_check_probe_and_export(http_server, local_ref, tmp_path):
    r = _igavox(None, "check", "--deep", http_server)
    assert r.returncode == 0 and "all sound (8 of 8 frames done" in r.stdout, r.stderr
    at = ["--at", "40,40,40", "--json"]
    a, b = _igavox(None, "probe", http_server, *at), _igavox(None, "probe", local_ref, *at)
    assert a.returncode == 0 and json.loads(a.stdout) == json.loads(b.stdout), a.stderr
    for src, name in ((http_server, "http"), (local_ref, "local")):
        assert _igavox(None, "export", "--format", "raw", src, "-o", str(tmp_path / name),
                       "--quiet").returncode == 0
    assert ((tmp_path / "http.labels.raw").read_bytes()
            == (tmp_path / "local.labels.raw").read_bytes())


def test_http_store_refuses_writes_with_one_line(http_server):
    r = _igavox(None, "check", "--repair", http_server)
    assert r.returncode == 2
    assert "http:// stores are read only; --repair needs a writable store" in one_line(r.stderr)
    r = _igavox(None, "voxelize", *RUN, "-o", http_server)
    assert r.returncode == 2 and "http:// stores are read only" in one_line(r.stderr)


def test_second_writer_is_refused_while_the_lock_is_held(remote_env, s3_store):
    with VoxelStore.open(s3_store, mode="r+"):
        r = _igavox(remote_env[0], "voxelize", *RUN, "-o", s3_store)
        line = one_line(r.stderr)
        assert r.returncode == 2
        assert f"is being written by pid {os.getpid()}" in line and "heartbeat" in line
        r = _igavox(remote_env[0], "check", "--repair", s3_store)
        assert r.returncode == 2 and "is being written by" in one_line(r.stderr)
    assert _igavox(remote_env[0], "check", "--repair", s3_store).returncode == 0


def _foreign_lock(fs, url, heartbeat_age: float) -> None:
    rec = {"token": "f" * 32, "pid": 1, "host": "another-host", "command": "igavox x",
           "since": "", "heartbeat": time.time() - heartbeat_age}
    fs.pipe_file(lock_url(url)[len("s3://"):], json.dumps(rec).encode())


def test_lock_of_another_host_is_taken_over_only_when_stale(s3, s3_store, monkeypatch):
    endpoint, fs = s3
    env = {**os.environ, "IGAVOX_LOCK_STALE_S": "5"}
    _foreign_lock(fs, s3_store, heartbeat_age=1)
    r = _igavox(endpoint, "check", "--repair", s3_store, env=env)
    assert r.returncode == 2 and "pid 1 on another-host" in one_line(r.stderr)
    _foreign_lock(fs, s3_store, heartbeat_age=30)
    r = _igavox(endpoint, "check", "--repair", s3_store, env=env)
    assert r.returncode == 0, r.stderr
    assert not fs.exists(lock_url(s3_store)[len("s3://"):])


def test_two_lock_takers_never_both_win(remote_env):
    url = f"s3://{BUCKET}/race.zarr"
    wins, errors = [], []

    def take():
        try:
            wins.append(RemoteLock(url).acquire())
        except IgavoxError as exc:
            errors.append(str(exc))
    threads = [threading.Thread(target=take) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(wins) == 1 and len(errors) == 5
    assert all("is being written by" in e for e in errors)
    wins[0].release()


def test_writer_that_lost_its_lock_commits_nothing(s3, remote_env):
    endpoint, fs = s3
    url = f"s3://{BUCKET}/lost.zarr"
    assert _igavox(endpoint, "voxelize", "demo:cube", "-r", "16", "--frames", "0:3",
                   "--quiet", "-o", url).returncode == 0
    store = VoxelStore.open(url, mode="r+")
    frame = store.read_frame(2)
    _foreign_lock(fs, url, heartbeat_age=0)      # taken over meanwhile
    with pytest.raises(IgavoxError, match="lost the writer lock"):
        store.write_frame(2, frame["labels"], frame["fields"], flags=frame.get("flags"))
    store.close()
    lock = json.loads(fs.cat_file(lock_url(url)[len("s3://"):]))
    assert lock["host"] == "another-host"        # the new holder's lock, left alone
    assert VoxelStore.open(url).pending() == []  # frame 2's record was not touched


def test_failed_chunk_put_leaves_the_frame_not_done(s3, remote_env, monkeypatch):
    import zarr
    endpoint, fs = s3
    url = f"s3://{BUCKET}/putfail.zarr"
    assert _igavox(endpoint, "voxelize", "demo:cube", "-r", "16", "--frames", "0:3",
                   "--quiet", "-o", url).returncode == 0
    store = VoxelStore.open(url, mode="r+")
    frame = store.read_frame(1)
    real = zarr.storage.FsspecStore.set
    puts = []

    async def failing(self, key, value):
        puts.append(key)
        if key.startswith("fields/height/c/1"):          # after the labels' chunk
            raise OSError("simulated: the connection broke during the PUT")
        return await real(self, key, value)
    monkeypatch.setattr(zarr.storage.FsspecStore, "set", failing)
    with pytest.raises(IgavoxError):
        store.write_frame(1, frame["labels"], frame["fields"], flags=frame.get("flags"))
    store.close()
    assert any(k.startswith("labels/") for k in puts)    # part of the frame was written
    monkeypatch.setattr(zarr.storage.FsspecStore, "set", real)
    after = VoxelStore.open(url)
    assert list(after.pending()) == [1]
    r = _igavox(endpoint, "check", url)
    assert r.returncode == 0 and "2 of 3 frames done" in r.stdout, r.stdout + r.stderr


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_endpoint_is_one_line(s3_store):
    endpoint = f"http://127.0.0.1:{_closed_port()}"
    r = _igavox(endpoint, "check", s3_store, env={**os.environ, "AWS_MAX_ATTEMPTS": "1"})
    assert r.returncode == 2
    assert "cannot reach the store" in one_line(r.stderr)


def test_missing_bucket_and_non_stores_are_one_line(s3):
    endpoint, fs = s3
    r = _igavox(endpoint, "check", "s3://no-such-bucket/x.zarr")
    assert r.returncode == 2 and "no bucket 'no-such-bucket'" in one_line(r.stderr)
    fs.pipe_file(f"{BUCKET}/foreign/notes.txt", b"not a store")
    fs.pipe_file(f"{BUCKET}/plain.zarr/zarr.json",
                 b'{"zarr_format": 3, "node_type": "group", "attributes": {}}')
    r = _igavox(endpoint, "probe", f"s3://{BUCKET}/foreign", "--at", "0,0,0")
    assert r.returncode == 2 and "no such voxel store" in one_line(r.stderr)
    r = _igavox(endpoint, "export", "--format", "raw", f"s3://{BUCKET}/plain.zarr", "-o",
                os.devnull + "-x")
    assert r.returncode == 2 and "not an igavox voxel store" in one_line(r.stderr)
    r = _igavox(endpoint, "voxelize", *RUN, "-o", f"s3://{BUCKET}/foreign")
    assert r.returncode == 2 and "not an igavox store" in one_line(r.stderr)
    assert fs.cat_file(f"{BUCKET}/foreign/notes.txt") == b"not a store"


def test_refused_credentials_are_one_line(tmp_path):
    port = _closed_port()
    env = {**os.environ, **FAKE_AWS, "INITIAL_NO_AUTH_ACTION_COUNT": "0"}
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1",
                               "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        endpoint = f"http://127.0.0.1:{port}"
        for args in (["check", f"s3://{BUCKET}/x.zarr"],
                     ["voxelize", *RUN, "-o", f"s3://{BUCKET}/x.zarr"]):
            r = _igavox(endpoint, *args, env={**os.environ, **FAKE_AWS})
            assert r.returncode == 2
            assert "access refused: check the credentials" in one_line(r.stderr)
    finally:
        server.kill()
        server.wait()


def test_protocol_without_its_package_is_one_line():
    try:
        import gcsfs  # noqa: F401
    except ImportError:
        r = _igavox(None, "check", "gs://bucket/run.zarr")
        assert r.returncode == 2 and "need the package gcsfs" in one_line(r.stderr)
    r = _igavox(None, "check", "nosuchproto://bucket/run.zarr")
    assert r.returncode == 2 and "unknown storage protocol" in one_line(r.stderr)
    r = _igavox(None, "--storage-option", "novalue", "check", "s3://b/x.zarr")
    assert r.returncode == 2 and "expected KEY=VALUE" in one_line(r.stderr)


def test_import_does_not_load_s3fs():
    code = "import sys, igavox, igavox.store, igavox.cli; print('s3fs' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "False", r.stderr


def test_fields_add_on_s3_writes_what_it_writes_locally(s3, tmp_path):
    endpoint, fs = s3
    url, local = f"s3://{BUCKET}/fields.zarr", str(tmp_path / "fields.zarr")
    run = ["demo:cube", "-r", "16", "--frames", "0:2", "--store-xi", "--quiet"]
    for out in (url, local):
        assert _igavox(endpoint, "voxelize", *run, "-o", out).returncode == 0
        r = _igavox(endpoint, "fields", "add", out, "demo:cube", "--field", "position:x")
        assert r.returncode == 0 and "added position_x" in r.stdout, r.stderr
    assert_same_store(fs, endpoint, url, local)


def test_file_urls_are_the_local_store(local_ref):
    r = _igavox(None, "check", f"file://{os.path.abspath(local_ref)}")
    assert r.returncode == 0 and "all sound (8 of 8 frames done" in r.stdout, r.stderr
    at = ["--at", "40,40,40", "--json"]
    a = _igavox(None, "probe", f"file://{os.path.abspath(local_ref)}", *at)
    assert json.loads(a.stdout) == json.loads(_igavox(None, "probe", local_ref, *at).stdout)


def test_exports_and_renders_to_a_url_are_refused_with_one_line(local_ref, tmp_path):
    for args in (["export", "--format", "raw", local_ref, "-o", f"s3://{BUCKET}/out"],
                 ["render", local_ref, "-o", f"s3://{BUCKET}/out.png"]):
        # (from another folder: PYTHONPATH made absolute, to import this same igavox)
        path = [os.path.abspath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                if p]
        r = _igavox(None, *args, cwd=tmp_path,
                    env={**os.environ, "PYTHONPATH": os.pathsep.join(path)})
        assert r.returncode == 2
        assert "written to local files, not to a URL" in one_line(r.stderr)
        assert os.listdir(tmp_path) == []                # no folder named 's3:'


def test_a_run_stopped_before_its_first_frame_leaves_no_store_on_s3(remote_env, monkeypatch,
                                                                    capsys):
    """As on local disk: a store created by a run that got no frame done is removed
    (every output is complete or absent), and the next run creates it anew."""
    from igavox.cli import main
    from igavox.voxelize.voxelizer import Voxelizer
    endpoint, fs = remote_env
    url = f"s3://{BUCKET}/stopped-early.zarr"

    def stopped(self, t):
        raise KeyboardInterrupt
    with monkeypatch.context() as m:
        m.setattr(Voxelizer, "frame", stopped)
        assert main(["voxelize", "demo:cube", "-r", "16", "--frames", "0:3", "--quiet",
                     "-o", url]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert fs.find(url[len("s3://"):]) == []
    assert main(["voxelize", "demo:cube", "-r", "16", "--frames", "0:3", "--quiet",
                 "-o", url]) == 0
    assert VoxelStore.open(url).complete
