"""The CUDA backend without a GPU: numba's simulator, PTX compilation, the errors.

The simulator runs the kernels as Python that calls the compiled CPU
functions, so it checks the backend's plumbing (uploads, output slots,
offsets, field columns, NaN of failed voxels, batch frames in flight, resume
across backends) against the CPU path; ``test_kernels_compile_to_ptx`` checks
that the CUDA target itself accepts every kernel and everything it calls,
for the argument types the simulator runs recorded.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import HAVE_SHARED

HERE = Path(__file__).parent


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    env.update(extra)
    return env


def _run(args, *, sim: bool, timeout=900, cwd=None):
    return _Child(args, sim=sim, cwd=cwd).result(timeout)


class _Child:
    """A helper process started now and waited for later (the three long helpers of
    this module overlap on two cores: 4.5 min one after the other in CI)."""

    def __init__(self, args, *, sim: bool, cwd=None):
        env = _env(NUMBA_ENABLE_CUDASIM="1") if sim else _env()
        self.args = [sys.executable, *args]
        self.proc = subprocess.Popen(self.args, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, cwd=cwd)
        self.done = None

    def result(self, timeout=900):
        if self.done is None:
            try:
                out, err = self.proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, err = self.proc.communicate()
            self.done = subprocess.CompletedProcess(self.args, self.proc.returncode, out, err)
        return self.done


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def children(tmp_path_factory):
    """The module's long helpers, started together: the simulator's frames (recording
    every kernel launch's types), its stores, then the PTX compile of those types."""
    tmp = tmp_path_factory.mktemp("cuda")
    sigs = tmp / "sigs.pkl"
    (tmp / "stores").mkdir()
    frames = _Child([str(HERE / "_cuda_sim.py"), "frames", str(sigs)], sim=True)
    stores = _Child([str(HERE / "_cuda_sim.py"), "stores", str(tmp / "stores")], sim=True)
    out = {"frames": frames.result(), "stores": stores}
    if out["frames"].returncode == 0:
        out["ptx"] = _Child([str(HERE / "_cuda_ptx.py"), "compile", str(sigs)], sim=False)
    return out


@pytest.fixture(scope="module")
def sim_frames(children):
    return children["frames"]


def test_simulator_frames_match_cpu(sim_frames):
    r = sim_frames
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    res = _last_json(r.stdout)["frames"]
    cases = {c["case"].rsplit(":", 1)[0] for c in res}
    want = {"cube:8:exact", "twisted_bar:12:exact", "heart:16:exact", "heart:16:nearest",
            "heart:16:shepard", "folded_cube:10:exact"}
    if HAVE_SHARED:
        want.add("gismo:hist2014/tensorBSpline.xml:10:exact")
    assert want <= cases, cases
    assert all(c["inside"] > 0 and c["max_abs_diff"] <= 1e-6 for c in res), res


def test_simulator_stores_sequential_batch_and_resume(children):
    r = children["stores"].result()
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    assert _last_json(r.stdout)["stores"] == ["batch", "resumed", "sequential"]


def test_kernels_compile_to_ptx(children):
    pytest.importorskip("numba_cuda", reason="numba-cuda is in the test extra")
    r = children["frames"]
    assert r.returncode == 0 and _last_json(r.stdout)["signatures"] >= 14, r.stderr[-4000:]
    r = children["ptx"].result()
    assert r.returncode == 0, r.stderr[-4000:]
    compiled = {line.split(":")[0] for line in r.stdout.splitlines() if "bytes of PTX" in line}
    assert {"raster_count_kernel", "raster_fill_kernel", "infill_kernel", "invert_kernel",
            "scatter_kernel", "gauss_kernel", "point_kernel", "xi_kernel",
            "failed_kernel", "extract_kernel", "fold_screen_kernel",
            "fold_exact_kernel"} <= compiled, r.stdout


def test_backend_cuda_without_gpu_is_one_line(tmp_path):
    out = tmp_path / "c.zarr"
    r = _run(["-m", "igavox", "voxelize", "demo:cube", "-r", "8", "--backend", "cuda",
              "-o", str(out)], sim=False, timeout=300)
    assert r.returncode != 0
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "--backend cuda:" in err[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_backend_auto_without_gpu_runs_on_cpu(tmp_path):
    out = tmp_path / "a.zarr"
    r = _run(["-m", "igavox", "voxelize", "demo:cube", "-r", "8", "--backend", "auto",
              "--frames", "0:2", "-o", str(out)], sim=False, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "backend: cpu (auto: " in r.stdout
    from igavox.store import VoxelStore
    s = VoxelStore.open(str(out))
    assert s.spec.parameters["backend"].startswith("cpu (auto")
    assert s.attrs["frames"][0]["frame"]["backend"].startswith("cpu")


def test_backend_name_is_checked():
    from igavox.errors import IgavoxError
    from igavox.voxelize.cuda import resolve_backend
    with pytest.raises(IgavoxError, match="--backend must be one of cpu, cuda, auto"):
        resolve_backend("gpu")
    assert resolve_backend("cpu") == ("cpu", "cpu")
