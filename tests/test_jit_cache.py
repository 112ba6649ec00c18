"""Where numba keeps the compiled tick kernels (sandbox.jit): an installed package whose
directory is not writable still gets its compiled code cached (in ``$FM_SANDBOX_CACHE/numba``),
and with no writable place at all the kernels are compiled in the process instead of
failing. Skipped without numba."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from sandbox import jit

pytestmark = pytest.mark.skipif(jit._load() is None, reason=jit.status() or "numba missing")

# one process: the package's __pycache__ taken as not writable (an installed package; the
# tests may run as root, for whom chmod makes nothing read-only) by sandbox.jit and by numba's
# in-tree cache, then the camera's kernel compiled and called; prints numba's
# cache misses and hits and the directory numba was pointed at
_CHILD = """
import os, numpy as np
from sandbox import jit
pkg = os.path.dirname(os.path.abspath(jit.__file__))
real = jit._writable
jit._writable = lambda d: False if d.startswith(pkg) else real(d)
jit._load()  # numba imported here, after the place was chosen
import numba.core.caching as C
def refuse(self):
    if self.get_cache_path().startswith(pkg):
        raise OSError("read-only package")
    return C._CacheLocator.ensure_cache_path(self)
C.InTreeCacheLocator.ensure_cache_path = refuse
from sandbox.world import camera
x = np.linspace(0.0, 1e-2, 10)
out = camera.measured_m(x, np.ones(10), 1e-4, 5e-5)
c = camera._MEASURED.compiled()
py = np.empty(10)
camera._MEASURED.py(x, np.ones(10), np.full(10, 1e-4), np.full(10, 5e-5), py)
print(sum(c.stats.cache_misses.values()),
      sum(c.stats.cache_hits.values()), os.environ.get("NUMBA_CACHE_DIR"),
      bool(np.array_equal(out, py)))
"""


@pytest.mark.slow  # several seconds: handed out first (tests/conftest.py)
def test_an_unwritable_package_keeps_its_compiled_kernels_in_the_sandbox_cache(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(FM_SANDBOX_CACHE=str(tmp_path / "cache"), HOME=str(tmp_path / "home"),
               XDG_CACHE_HOME=str(tmp_path / "xdg"))
    runs = [subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                           text=True, timeout=120, check=True).stdout.split()
            for _ in range(2)]
    where = str(tmp_path / "cache" / "numba")
    # the first process compiled (a miss) and wrote the cache there; the second loaded it
    assert runs[0] == ["1", "0", where, "True"], runs[0]
    assert runs[1] == ["0", "1", where, "True"], runs[1]
    kept = [p.name for p in (tmp_path / "cache" / "numba").rglob("*") if p.is_file()]
    assert any(n.startswith("camera._measured-") and n.endswith(".nbc") for n in kept), kept
    # nothing in numba's own user cache: FM_SANDBOX_CACHE was the place
    assert not (tmp_path / "home").exists() and not (tmp_path / "xdg").exists()


def _triple(x, out):
    for i in range(x.shape[0]):
        out[i] = 3.0 * x[i]


def test_with_no_writable_cache_the_kernel_compiles_in_process(monkeypatch, capsys):
    import numba.core.caching as C

    def refuse(self):
        raise OSError("read-only")

    for cls in (C.UserProvidedCacheLocator, C.InTreeCacheLocator, C.UserWideCacheLocator):
        monkeypatch.setattr(cls, "ensure_cache_path", refuse)
    monkeypatch.setattr(jit, "_noted", False)
    k = jit.Kernel(_triple)
    out = np.zeros(jit.THRESHOLD)
    k(jit.THRESHOLD, np.arange(float(jit.THRESHOLD)), out)  # numba's "no locator" without it
    assert out.tolist() == [3.0 * i for i in range(jit.THRESHOLD)]
    assert k.compiled() is not None  # numba's, not the Python source
    jit.Kernel(_triple).compiled()  # a second kernel: no second line
    err = capsys.readouterr().err
    assert err.count("cannot be cached") == 1, err
