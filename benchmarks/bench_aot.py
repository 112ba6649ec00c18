"""Issue 25: the tick kernels' source compiled ahead of time (Cython, mypyc) against numba.

``python -m benchmarks.bench_aot [--build DIR] [--repeats 5] [--variants ...] [--fma]``

The same five kernels as ``benchmarks/bench_one_loop.py`` (the camera's measurement, the PI +
FF tick, Setup 1's map and force, the PI's saturation: one tick of N entries, N = 1, 250,
10,000), in fresh processes, CPU time (``time.process_time``, best and median of
``--repeats``), for:

* ``python``: the package's source, uncompiled (the reference);
* ``numba``: ``sandbox.jit``'s compilation of it (from a warm disk cache);
* ``cython``: copies of the kernels' modules (``world/camera.py``, ``control/controller.py``,
  ``magnetics/actuation.py``, ``magnetics/fields.py``) cythonized as they are (pure-Python
  mode, no types);
* ``cython+pxd``: the same with augmenting ``.pxd`` files (typed memoryviews, C doubles for
  the locals; the ``.py`` untouched; the text below, :data:`PXD`);
* ``mypyc``: the same modules through mypyc (those that compile and import: see the
  output's ``build``; the others stay the Python source);
* ``cython-kernels``: the five kernels' source alone, copied by ``inspect.getsource`` into a
  module of their own whose .pxd maps ``math`` and ``np`` to libm (no Python call left in
  the loops) and without bounds checks, as numba compiles them: what Cython reaches when
  the kernels live apart from the rest of their modules.

Each copy lives in ``DIR/<variant>/sandbox`` (``--build``; a temporary directory if not
given) and is imported in its own process with ``PYTHONPATH`` there. C flags: Python's own
(``sysconfig``) plus ``-ffp-contract=off -fno-fast-math``; ``--fma`` also builds
``cython+pxd`` with ``-march=native`` and GCC's default contraction (``cython+pxd-native``)
to show what FMA contraction does to the bits. For every variant: build time (wall and CPU
of the compiler processes), FMA instructions in the built libraries (``objdump``), import
time of the kernels' modules plus the first tick (fresh process, median of 5), and parity:
two ticks on inputs with every branch taken (NaN times, inactive entries, feed-forward off,
zero noise and pixel size, singular geometry, saturated currents), every output compared
bit for bit with the Python source's.

On a shared machine one variant's figures move by up to 2x from run to run (CPU time
included): read the ratios within one run; ``--no-build --build DIR`` measures the copies
of an earlier run again.

Needs Cython and mypy (``pip install cython mypy``) and a C compiler; without them, one
line says what is skipped.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

#: the kernels' modules (dotted, relative to the package root's parent), the one the others
#: import first (a module whose import fails takes its importers with it)
MODULES = ("sandbox.magnetics.fields", "sandbox.world.camera", "sandbox.control.controller",
           "sandbox.magnetics.actuation")
FLAGS = ["-ffp-contract=off", "-fno-fast-math"]

#: augmenting declarations: types only, the logic stays in the .py
PXD = {
    "sandbox/world/camera.pxd": """\
cimport cython

@cython.locals(i=Py_ssize_t, v=cython.double, p=cython.double)
cpdef _measured(const double[:] xt, const double[:] e, const double[:] std, const double[:] pix,
                double[:] out)
""",
    "sandbox/control/controller.pxd": """\
cimport cython
# the module calls only math.isnan: libc's (the same IEEE test), not a Python call an entry
from libc cimport math

@cython.locals(i=Py_ssize_t, e=cython.double, step=cython.double, g=cython.double,
               b=cython.double, v=cython.double)
cpdef _pi_tick(double t, const double[:] x, const double[:] xd, const double[:] vd,
               const double[:] ad, const cython.uchar[:] active, const double[:] kp,
               const double[:] ki, const double[:] c, const double[:] m,
               const cython.uchar[:] ff, const cython.uchar[:] aw, const double[:] bound,
               double[:] integral, double[:] t_prev, const double[:] excess, double[:] f)

@cython.locals(i=Py_ssize_t, ex=cython.double)
cpdef _pi_saturation(const double[:] d, const double[:] a, const cython.uchar[:] saturated,
                     const cython.uchar[:] active, const cython.uchar[:] rounding,
                     double[:] excess)
""",
    "sandbox/magnetics/actuation.pxd": """\
cimport cython

cdef double R_MIN_M

@cython.locals(i=Py_ssize_t, rs=cython.double, d=cython.double, r=cython.double,
               sign=cython.double, singular=cython.bint, b_h=cython.double, c=cython.double,
               lim=cython.double, cl=cython.double)
cpdef _setup1_command(const double[:] f, const double[:] x, const double[:] xm,
                      const double[:] a, const double[:] mom, const double[:] k,
                      const double[:] imax, double[:] cur, cython.uchar[:] sat,
                      signed char[:] reason)

@cython.locals(i=Py_ssize_t, rs=cython.double, d=cython.double, r=cython.double,
               sign=cython.double, b=cython.double)
cpdef _setup1_force(const double[:] cur, const double[:] x, const double[:] xm,
                    const double[:] a, const double[:] mom, const double[:] k, double[:] out)
""",
}

#: ``cython-kernels``: the five kernels' source (``inspect.getsource``, the ``@scalar``
#: mark dropped) in a module of their own, where a .pxd can map ``math`` and ``np`` to libm:
#: what Cython reaches once no Python call is left in the loops (an experiment: the
#: package's modules use more of ``math`` than libm has, so the mapping needs such a module)
KERNELS_MODULE = "fm_aot_kernels"
_KERNELS_PXD = """\
cimport cython
cimport fm_aot_libm as math
cimport fm_aot_libm as np
cdef double MU0
cdef double R_MIN_M

cdef inline double equatorial_field_t(double moment_a_m2, double r_m) noexcept
""" + "".join(text.split("\n", 1)[1].replace("from libc cimport math\n", "").replace(
    "# the module calls only math.isnan: libc's (the same IEEE test), not a Python call an "
    "entry\n", "").replace("cdef double R_MIN_M\n", "") for text in PXD.values())
_LIBM_PXD = """\
# libm under the names of Python's math that the kernels call (and numpy's rint)
cdef extern from "math.h":
    double pow(double, double) nogil
    bint isnan(double) nogil
    bint isfinite(double) nogil
    double rint(double) nogil
    const double pi "M_PI"
"""


def _kernels_source() -> str:
    import inspect

    from sandbox.control import controller as ctl
    from sandbox.magnetics import actuation as act
    from sandbox.magnetics import fields
    from sandbox.magnetics.onaxis import R_MIN_M
    from sandbox.physics import MU0
    from sandbox.world import camera as cam

    out = ["import math", "import numpy as np", f"MU0 = {MU0!r}", f"R_MIN_M = {R_MIN_M!r}"]
    for f in (fields.equatorial_field_t, cam._measured, ctl._pi_tick, act._setup1_command,
              act._setup1_force, ctl._pi_saturation):
        out.append("\n" + "\n".join(ln for ln in inspect.getsource(f).splitlines()
                                     if not ln.startswith("@")))
    return "\n".join(out) + "\n"


_SETUP = """
import sys
from setuptools import Extension, setup
from Cython.Build import cythonize
mods, flags = sys.argv[1].split(","), sys.argv[2].split()
checks = sys.argv[3] == "checks"
exts = [Extension(m, [m.replace(".", "/") + ".py"], extra_compile_args=flags) for m in mods]
setup(ext_modules=cythonize(exts, language_level=3, quiet=True, compiler_directives={
      "boundscheck": checks, "wraparound": checks}), script_args=["build_ext", "--inplace"])
"""

# one variant's figures, in a fresh process whose sys.path starts at the variant's copy
_TICKS = """
import json, math, statistics, sys, time
sys.path[:0] = [sys.argv[1], sys.argv[2]]  # the variant's sandbox first, then the benchmarks
from benchmarks.bench_one_loop import _inputs
from benchmarks.bench_aot import _kernels, parity_inputs, parity_outputs, tick_calls
compiled, repeats = sys.argv[3] == "numba", int(sys.argv[4])
k = _kernels(compiled)[1]  # the PI tick: where it comes from, what it is
out = {"file": sys.modules[k.__module__].__file__, "kernel_type": type(k).__name__}
out["parity"] = {k: v.tobytes().hex() for k, v in parity_outputs(parity_inputs(), compiled).items()}
def best(go, n):
    go()
    reps = max(3, min(5000, int(3e5 / n)))
    ts = []
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(reps):
            go()
        ts.append((time.process_time() - t) / reps * 1e6)
    return {"best_us": min(ts), "median_us": statistics.median(ts)}
for n in (1, 250, 10000):
    calls = tick_calls(_inputs(n), compiled)
    def go():
        for _, c in calls:
            c()
    out[f"N={n}"] = best(go, n)
    if n == 250:
        out["N=250 per kernel"] = {name: best(c, n)["best_us"] for name, c in calls}
print(json.dumps(out))
"""

_IMPORT = """
import sys, time
sys.path[:0] = [sys.argv[1], sys.argv[2]]
t = time.process_time()
import sandbox.world.camera, sandbox.control.controller, sandbox.magnetics.actuation
from benchmarks.bench_one_loop import _inputs
from benchmarks.bench_aot import tick_calls
for _, c in tick_calls(_inputs(8), sys.argv[3] == "numba"):
    c()
print(time.process_time() - t)
"""


def parity_inputs(n: int = 2000) -> dict[str, Any]:
    """``bench_one_loop``'s inputs with every branch of the five kernels taken somewhere."""
    import numpy as np

    from benchmarks.bench_one_loop import _inputs

    d = _inputs(n)
    r = np.random.default_rng(1)
    d["t_prev"][::7] = np.nan  # the integral's first tick
    d["active"][::5] = False
    d["ff"][::3] = False
    d["std"][::11] = 0.0
    d["pix"][::13] = 0.0
    d["x"][::17] = d["xm"][::17]  # singular geometry
    d["kp"][::4] *= 1e4  # saturated currents
    d["excess"][:] = r.normal(0, 1e-6, n)
    d["integral"][:] = r.normal(0, 1e-2, n)
    d["rounding"][::9] = True
    return d


def _kernels(compiled: bool) -> list[Any]:
    if os.environ.get("BENCH_AOT_KERNELS"):  # the cython-kernels variant's module
        import importlib

        k = importlib.import_module(os.environ["BENCH_AOT_KERNELS"])
        return [k._measured, k._pi_tick, k._setup1_command, k._setup1_force,
                k._pi_saturation]
    from sandbox.control import controller as ctl
    from sandbox.magnetics import actuation as act
    from sandbox.world import camera as cam

    ks = [cam._MEASURED, ctl._PI_TICK, act._SETUP1_COMMAND, act._SETUP1_FORCE,
          ctl._PI_SATURATION]
    return [k.compiled() if compiled else k.py for k in ks]


def tick_calls(d: dict[str, Any], compiled: bool, t: float = 0.5) -> list[tuple[str, Any]]:
    """The five kernels' calls of one tick on ``d`` (``bench_one_loop._kernel_tick``'s), by
    name, outputs into arrays of their own (``d``'s state arrays move on)."""
    import numpy as np

    meas, pi, cmd, frc, sat = _kernels(compiled)
    n = d["x"].shape[0]
    x, f, cur, force = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    s, reason = np.empty(n, bool), np.empty(n, np.int8)
    d["_out"] = {"x": x, "f": f, "cur": cur, "sat": s, "reason": reason, "force": force}
    return [
        ("camera", lambda: meas(d["x"], d["noise"], d["std"], d["pix"], x)),
        ("pi_tick", lambda: pi(t, x, d["xd"], d["vd"], d["ad"], d["active"], d["kp"], d["ki"],
                               d["c"], d["m"], d["ff"], d["aw"], d["bound"], d["integral"],
                               d["t_prev"], d["excess"], f)),
        ("setup1_command", lambda: cmd(f, x, d["xm"], d["a"], d["mom"], d["k"], d["imax"],
                                       cur, s, reason)),
        ("setup1_force", lambda: frc(cur, x, d["xm"], d["a"], d["mom"], d["k"], force)),
        ("pi_saturation", lambda: sat(f, force, s, d["active"], d["rounding"], d["excess"])),
    ]


def parity_outputs(d: dict[str, Any], compiled: bool) -> dict[str, Any]:
    """Every output and state array after two ticks (t = 0.5 s, 0.52 s) of the kernels."""
    d = {k: v.copy() for k, v in d.items()}
    res: dict[str, Any] = {}
    for tick, t in enumerate((0.5, 0.52)):
        for _, call in tick_calls(d, compiled, t):
            call()
        for name, v in [*d["_out"].items(), ("excess", d["excess"]),
                        ("integral", d["integral"]), ("t_prev", d["t_prev"])]:
            res[f"{name}@{tick}"] = v.copy()
    return res


def _copy(dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    shutil.copytree(ROOT / "sandbox", dst / "sandbox",
                    ignore=shutil.ignore_patterns("__pycache__"))


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run_build(argv: list[str], cwd: Path, env: dict[str, str]) -> dict[str, Any]:
    c0, t0 = _child_cpu(), time.perf_counter()
    r = subprocess.run(argv, cwd=cwd, env={**os.environ, **env}, capture_output=True,
                       text=True)
    out: dict[str, Any] = {"ok": r.returncode == 0, "wall_s": time.perf_counter() - t0,
                           "cpu_s": _child_cpu() - c0}
    if r.returncode:
        errs = [ln for ln in (r.stdout + r.stderr).splitlines() if "error" in ln.lower()]
        out["errors"] = errs[:10] or (r.stdout + r.stderr).splitlines()[-5:]
    return out


def _fma_count(variant: Path) -> int | None:
    """FMA instructions in the variant's built libraries (None without objdump)."""
    if shutil.which("objdump") is None:
        return None
    n = 0
    for so in (variant / "sandbox").rglob("*.so"):
        if "_fmkernel" in so.name:  # the plant's C, built by the package with its own flags
            continue
        dis = subprocess.run(["objdump", "-d", str(so)], capture_output=True, text=True).stdout
        n += sum(("vfmadd" in ln or "vfmsub" in ln or "vfnmadd" in ln or "vfnmsub" in ln
                  or "\tfmadd" in ln or "\tfmsub" in ln) for ln in dis.splitlines())
    return n


def build(base: Path, variant: str) -> dict[str, Any]:
    """Copy the package to ``base/variant`` and compile the kernels' modules there."""
    dst = base / variant
    _copy(dst)
    if variant == "mypyc":
        # mypyc type-checks and compiles the modules as one group: a module it rejects
        # fails the group, so the rejected ones are reported and the rest built again
        # (mypy's settings from the checkout; a pyproject.toml in the copy would be read by
        # setuptools too)
        mods = list(MODULES)
        res: dict[str, Any] = {"failed": {}}
        for _ in range(len(MODULES)):
            paths = [m.replace(".", "/") + ".py" for m in mods]
            r = _run_build([sys.executable, "-m", "mypyc", "--config-file",
                            str(ROOT / "pyproject.toml"), *paths], dst,
                           {"CFLAGS": " ".join(FLAGS)})
            res.setdefault("attempts", []).append(r)
            if r["ok"]:
                break
            bad = {m for m in mods for e in r["errors"] if m.replace(".", "/") + ".py" in e}
            if not bad:
                break
            for m in bad:
                res["failed"][m] = [e for e in r["errors"] if m.replace(".", "/") in e]
            mods = [m for m in mods if m not in bad]
        res["compiled"] = mods if res["attempts"][-1]["ok"] else []
        res["ok"] = bool(res["compiled"])
        res["wall_s"] = sum(a["wall_s"] for a in res["attempts"])
        res["cpu_s"] = sum(a["cpu_s"] for a in res["attempts"])
    else:
        flags, mods, checks = list(FLAGS), list(MODULES), "checks"
        if variant == "cython-kernels":
            (dst / f"{KERNELS_MODULE}.py").write_text(_kernels_source())
            (dst / f"{KERNELS_MODULE}.pxd").write_text(_KERNELS_PXD)
            (dst / "fm_aot_libm.pxd").write_text(_LIBM_PXD)
            mods, checks = [KERNELS_MODULE], "nochecks"  # as numba: no bounds checks
        if variant.startswith("cython+pxd"):
            for rel, text in PXD.items():
                (dst / rel).write_text(text)
        if variant.endswith("-native"):
            flags = ["-march=native"]  # GCC's default -ffp-contract=fast, FMA available
        (dst / "setup_aot.py").write_text(_SETUP)
        res = _run_build([sys.executable, "setup_aot.py", ",".join(mods), " ".join(flags),
                          checks], dst, {})
        res["flags"] = sysconfig.get_config_var("CFLAGS") + " " + " ".join(flags)
        res["compiled"] = mods if res["ok"] else []
    for m in list(res["compiled"]):
        # a module that compiles may still fail at import: its library goes, so that the
        # copy imports its .py (the Python source) instead, and the reason is reported
        p = subprocess.run([sys.executable, "-c", f"import {m}"], cwd=dst,
                           capture_output=True, text=True)
        if p.returncode:
            res.setdefault("import_failed", {})[m] = (p.stderr.strip().splitlines() or ["?"])[-1]
            res["compiled"].remove(m)
            for so in (dst / m.replace(".", "/")).parent.glob(m.rsplit(".", 1)[1] + ".*.so"):
                so.unlink()
    res["fma_instructions"] = _fma_count(dst)
    return res


def measure(path: Path, variant: str, repeats: int) -> dict[str, Any]:
    """Per-tick CPU, parity outputs and import + first-tick CPU, each in a fresh process."""
    mode = "numba" if variant == "numba" else "python"
    env = {**os.environ}
    if variant != "numba":
        env["FM_SANDBOX_JIT"] = "python"
    if variant == "cython-kernels":
        env["BENCH_AOT_KERNELS"] = KERNELS_MODULE
    r = subprocess.run([sys.executable, "-c", _TICKS, str(path), str(ROOT), mode,
                        str(repeats)], capture_output=True, text=True, cwd=path, env=env)
    if r.returncode:
        return {"error": (r.stderr.strip().splitlines() or ["?"])[-1]}
    out: dict[str, Any] = json.loads(r.stdout)
    imp = []
    for _ in range(5):
        r = subprocess.run([sys.executable, "-c", _IMPORT, str(path), str(ROOT), mode],
                           capture_output=True, text=True, cwd=path, env=env, check=True)
        imp.append(float(r.stdout))
    out["import_and_first_tick_cpu_s"] = statistics.median(imp)
    if variant == "numba":  # the same into an empty cache: numba compiles the five kernels
        with tempfile.TemporaryDirectory() as cache:
            r = subprocess.run([sys.executable, "-c", _IMPORT, str(path), str(ROOT), mode],
                               capture_output=True, text=True, cwd=path, check=True,
                               env={**env, "NUMBA_CACHE_DIR": cache})
        out["import_and_first_tick_cold_cache_cpu_s"] = float(r.stdout)
    return out


def _parity(ref: dict[str, str], got: dict[str, str]) -> dict[str, Any]:
    import numpy as np

    diff = {}
    for k, v in ref.items():
        if got.get(k) != v:
            a, b = (np.frombuffer(bytes.fromhex(h), np.uint8) for h in (v, got.get(k, "")))
            diff[k] = int(np.count_nonzero(a != b)) if a.shape == b.shape else "shape"
    return {"identical": not diff, "differing_bytes": diff}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_aot")
    ap.add_argument("--build", help="where the compiled copies go (default: a temporary dir)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--variants", nargs="+",
                    default=["python", "numba", "cython", "cython+pxd", "mypyc",
                             "cython-kernels"])
    ap.add_argument("--fma", action="store_true",
                    help="also cython+pxd built with -march=native and FMA contraction")
    ap.add_argument("--no-build", action="store_true", help="measure the copies in --build")
    a = ap.parse_args(argv)
    have = {"cython": importlib.util.find_spec("Cython") is not None,
            "mypyc": importlib.util.find_spec("mypyc") is not None}
    # the Python source first: the reference of every other variant's parity
    variants = ["python"] + [v for v in a.variants if v != "python"] + (
        ["cython+pxd-native"] if a.fma else [])
    missing = [v for v in variants if v not in ("python", "numba")
               and not have["mypyc" if v == "mypyc" else "cython"]]
    if missing:
        print(f"bench_aot: skipped {', '.join(missing)} (pip install cython mypy)")
        variants = [v for v in variants if v not in missing]
    if not any(v not in ("python", "numba") for v in variants):
        return 0
    tmp = None if a.build else tempfile.TemporaryDirectory()
    base = Path(a.build or tmp.name).resolve()  # type: ignore[union-attr]
    res: dict[str, Any] = {"load_average_start": os.getloadavg(), "build": {}, "ticks": {}}
    for v in variants:
        if v not in ("python", "numba") and not a.no_build:
            res["build"][v] = build(base, v)
            print(f"built {v}: {json.dumps(res['build'][v])}", file=sys.stderr)
    ref = None
    for v in variants:
        path = ROOT if v in ("python", "numba") else base / v
        if v not in ("python", "numba") and not (path / "sandbox").is_dir():
            continue
        m = measure(path, v, a.repeats)
        got = m.pop("parity", None)
        if v == "python":
            ref = got
        elif got is not None and ref is not None:
            m["parity"] = _parity(ref, got)
        res["ticks"][v] = m
        print(f"measured {v}: {json.dumps(m)}", file=sys.stderr)
    res["load_average_end"] = os.getloadavg()
    print(json.dumps(res, indent=2))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
