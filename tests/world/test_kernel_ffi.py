"""The kernel's cffi declarations from the cache (sandbox.cbuild.cached_ffi): no pycparser at
run time, the same types and layout as the declarations parsed in-line, a fallback that says
why it was taken."""

from __future__ import annotations

import subprocess
import sys

from sandbox import cbuild
from sandbox.world import kernel as kmod

# a function-pointer typedef taking a pointer to the struct that holds it: reached first, an
# out-of-line FFI builds it twice and cffi aborts (the kernel's fm_cp_velocity_fn is one)
SELF_REF = ("typedef struct b b; typedef void (*pfn)(b *body, double dt);",
            "struct b { pfn f; double x; }; typedef struct { b *p; pfn g; } holder;")


def test_the_kernels_ffi_is_the_cached_one_with_the_parsed_layout():
    assert kmod.FFI_DETAIL.startswith("cached "), kmod.FFI_DETAIL
    parsed = cbuild._parsed_ffi(kmod.DECLARATIONS)
    assert cbuild.ffi_layout(kmod.ffi) == cbuild.ffi_layout(parsed)
    assert kmod.ffi.sizeof("fm_world") == parsed.sizeof("fm_world") > 0


def test_a_run_imports_no_c_parser():
    code = ("import sys; from sandbox.world import kernel; from sandbox.tasks import get;"
            "m = get('setup1'); w = m.make_world(m.default_params()); w.step();"
            "print(kernel.FFI_DETAIL.split()[0], 'pycparser' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out == ["cached", "False"], out


def test_any_first_use_order_works_and_the_file_is_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path))
    # in a subprocess: without the realization at load, typeof("pfn") first aborts it
    code = ("from sandbox.cbuild import cached_ffi; import sys;"
            f"ffi, how = cached_ffi('t', {SELF_REF!r});"
            "print(how.split()[0], ffi.typeof('pfn').kind, ffi.sizeof('holder'))")
    for _ in range(2):  # generated, then read
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0 and r.stdout.split() == ["cached", "function", "16"], r
    (path,) = tmp_path.glob("t-ffi-*.py")
    path.write_text("this is not python")  # a broken cache file is made again
    ffi, how = cbuild.cached_ffi("t", SELF_REF)
    assert how == f"cached {path}" and "_cffi_backend" in path.read_text()


def test_a_failed_check_falls_back_to_parsing_and_says_why(tmp_path, monkeypatch):
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path))
    real = cbuild.ffi_layout
    monkeypatch.setattr(cbuild, "ffi_layout", lambda ffi: [["changed"], *real(ffi)])
    ffi, how = cbuild.cached_ffi("t", SELF_REF)
    assert how == "parsed at import (the check's layout differs from the parsed one)", how
    assert ffi.sizeof("holder") == 16
    (path,) = tmp_path.glob("t-ffi-*.py")
    before = path.read_text()
    monkeypatch.setattr(cbuild, "_generate_ffi", None)  # not tried again: the file says why
    assert cbuild.cached_ffi("t", SELF_REF)[1] == how and path.read_text() == before


def test_a_cache_that_cannot_be_written_parses_in_line(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path / "file"))  # a file, not a folder
    ffi, how = cbuild.cached_ffi("t", SELF_REF)
    assert how.startswith("parsed at import (") and "no cache" not in how, how
    assert ffi.typeof("pfn").kind == "function"


def test_a_check_that_could_not_run_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("FM_SANDBOX_CACHE", str(tmp_path))
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-python"))
    ffi, how = cbuild.cached_ffi("t", SELF_REF)
    assert how.startswith("parsed at import (OSError: the check did not run"), how
    assert list(tmp_path.iterdir()) == []  # tried again next time
