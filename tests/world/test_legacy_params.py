"""An old ``params.json`` still replays as it did.

``legacy/`` holds ``params.json`` files of every scenario at seed 0 written by earlier versions
with their own code, and in each folder ``checksums.json``, the SHA-256 of the truth and
actuator columns those runs gave (the same hash as ``test_golden.py``):

* ``legacy/``: format 1, main at 06fcf69 (the last version before ``params.json`` had a
  ``format`` key);
* ``legacy/format1-8184bb3/``: format 1, main at 8184bb3 (before the rig-like plant, the
  controllers' registry and the needle capacity: 65 to 68 parameters fewer; no identify
  scenario yet). Hashes from that commit's own ``sandbox run NAME --seed 0 --no-plots`` log;
* ``legacy/format2/``: format 2, main at 478aed1 (the landing of 2026-12-15);
* ``legacy/format1-8c9919a/``: format 1, main at 8c9919a, two commits before 85776bb
  changed the anti-windup (the file takes ``control.anti_windup_rounding`` true, the old law).
  Hashes from that commit's own ``sandbox run NAME --seed 0 --no-plots`` with numpy's AVX-512
  dispatch off (``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL"``, ``OPENBLAS_CORETYPE=SkylakeX``):
  its maps took ``r**3``/``r**4`` of numpy arrays, which numpy computes with its AVX-512 (SVML)
  ``pow`` where the CPU has it, 1 ulp off libm's in about 5 % of cases, and the old law steers
  the integral on the sign of a rounding-level difference. Without AVX-512 those powers are
  libm's, as in today's maps (0815eb5), and every scenario but two-marbles replays to the bit.
  Its run on an AVX-512 CPU was that CPU's bits only (setup1 0.047 mm from the libm run).
  two-marbles is not here: 8c9919a solved its 2x2 system with LAPACK; today's closed form
  (13cb6e1) replays it within 0.29 mm (the old law makes a last-bit change grow).

* ``legacy/format3-46f0583/``: format 3, main at 46f0583, ``three-marbles`` (10 s, seed 0)
  with its first layout, by the name ``three-marbles``; the scenario's default is now the
  design tool's (``three-marbles-designed``), and the first layout keeps its name so that such
  a file replays. Hash from that commit's own run.

* ``legacy/format3-coils/``: not an old run but a pinned one of a path no default scenario
  takes, an actuator array's small coils (``three-marbles`` with the built-in layout
  ``three-marbles-coil``, 3 s): its hash, recorded when the coils' field moved to the plain
  floats of ``sandbox.magnetics.loops``, makes ``.ci/bits`` check that path on every CPU
  setting (the numpy field model it took before gave three different runs under three).

New parameters or new defaults must not move these runs: a key a file lacks takes the value its
writer's version had, from :mod:`sandbox.params_history`, which must know every parameter of
the current tree (:func:`test_every_parameter_is_in_every_format_record`).

These files are never regenerated: they are the record of what those runs did. One exception,
made once: the ``two-marbles`` checksums were recorded when the two-marble map solved its 2x2
system with LAPACK (``np.linalg.solve``), whose last bits depend on the CPU's BLAS kernels (they
replayed only under ``OPENBLAS_CORETYPE=SkylakeX``). The map now solves it in closed form (the
same bits on every CPU); the format-1 files' run moved by at most 4e-14 m, the format-2 file's
(the default run at seed 0) by 17 um at its end (a camera pixel flip at t = 29.67 s), and the
checksums were re-recorded from the closed form. (8184bb3's own two-marbles run under SkylakeX
kernels gave the LAPACK hash 06fcf69's did, 4f92374d...; its file takes the closed form's
f5a98f77..., 06fcf69's, as the two versions ran the same two-marble run.)
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_golden import checksum

from sandbox import params_history
from sandbox.errors import ConfigError
from sandbox.params import PARAMS_FORMAT, default_params, flatten, load_file, to_dict
from sandbox.tasks import SCENARIOS, get

LEGACY = Path(__file__).with_name("legacy")


#: each recorded folder and the format its files have
FOLDERS = {LEGACY: 1, LEGACY / "format1-8184bb3": 1, LEGACY / "format2": 2,
           LEGACY / "format1-8c9919a": 1, LEGACY / "format3-46f0583": 3,
           LEGACY / "format3-coils": 3}


def _cases() -> list[tuple[str, str]]:
    return [(d.name, name) for d in FOLDERS
            for name in sorted(json.loads((d / "checksums.json").read_text()))]


def _folder(name: str) -> Path:
    return next(d for d in FOLDERS if d.name == name)


@pytest.mark.parametrize(("folder", "name"), _cases())
def test_old_params_replay_bit_for_bit(folder: str, name: str) -> None:
    d = _folder(folder)
    want = json.loads((d / "checksums.json").read_text())[name]
    got = checksum(name, 0, config=str(d / f"{name}.params.json"))
    assert got["ticks"] == want["ticks"], f"{folder}/{name}: the run's length moved"
    assert got["sha256"] == want["sha256"], f"{folder}/{name}: an old params.json no longer replays"


def test_recorded_files_have_their_format() -> None:
    for d, fmt in FOLDERS.items():
        for f in d.glob("*.params.json"):
            assert json.loads(f.read_text()).get("format", 1) == fmt, f


def _current_keys() -> dict[str, dict[str, object]]:
    """Every scenario's parameters and defaults in the current tree."""
    return {name: flatten(to_dict(get(name).default_params())) for name in SCENARIOS}


@pytest.mark.parametrize("fmt", range(1, PARAMS_FORMAT + 1))
def test_every_parameter_is_in_every_format_record(fmt: int) -> None:
    """A parameter added to the tree needs a row in ``sandbox.params_history.ADDED``."""
    for name, keys in _current_keys().items():
        rec = params_history.record(fmt, name)
        missing = sorted(set(keys) - set(rec))
        assert not missing, (
            f"scenario {name}: format {fmt} has no record of {missing}; add each to "
            "sandbox/params_history.py ADDED with schema "
            f"{params_history.PARAMS_SCHEMA + 1}, the commit, 'default' (its default now) and "
            "'before' (the value that reproduces runs from before it existed)"
        )
        stale = sorted(set(rec) - set(keys))
        assert not stale, f"scenario {name}: format {fmt} records {stale}, not parameters now"


def test_added_rows_are_whole() -> None:
    keys = set().union(*(set(k) for k in _current_keys().values()))
    for key, row in params_history.ADDED.items():
        assert key in keys, key
        assert {"schema", "commit", "before", "default", "why"} <= set(row), key
        assert 1 <= row["schema"] <= params_history.PARAMS_SCHEMA, key
        assert len(row["commit"]) == 40, key
    # the current format's first writer had every key but those added since it
    first = params_history.FORMATS[PARAMS_FORMAT]
    assert first["last_writer"] is None


def test_a_written_file_says_who_wrote_it(tmp_path: Path) -> None:
    from sandbox import __version__
    from sandbox.params import params_document

    doc = params_document(default_params(), "setup1")
    assert doc["format"] == PARAMS_FORMAT
    assert doc["written_by"] == {"package": __version__, "schema": params_history.PARAMS_SCHEMA}
    # a file that says its schema is filled only with keys added after that revision
    p = tmp_path / "params.json"
    newest = max((kv for kv in params_history.ADDED.items()
                  if not kv[0].startswith("task.") and "until_schema" not in kv[1]),
                 key=lambda kv: kv[1]["schema"])
    key, row = newest
    block, _, field = key.partition(".")
    doc["params"][block].pop(field)
    doc["params"]["marble"].pop("beta")
    doc["written_by"]["schema"] = row["schema"] - 1
    p.write_text(json.dumps(doc))
    flat = load_file(p)
    assert flat[key] == row["before"]
    assert "marble.beta" not in flat  # the writer had it: a hand edit, today's default then


def test_a_legacy_file_lacking_a_key_takes_the_old_value(tmp_path: Path) -> None:
    """The issue's case: an 8184bb3 extract lacks needle.finite_capacity, on by default now."""
    f = LEGACY / "format1-8184bb3" / "extract.params.json"
    doc = json.loads(f.read_text())
    assert "finite_capacity" not in doc["params"]["needle"]
    assert default_params().needle.finite_capacity
    flat = load_file(f)
    assert flat["needle.finite_capacity"] is False
    assert flat["capillary.pull_off_model"] == "fixed"
    assert flat["field_table.mode"] == "direct"
    assert "task.settle_s" not in flat  # a carry key: not in an extract file
    carry = load_file(LEGACY / "format1-8184bb3" / "carry.params.json")
    assert carry["task.settle_s"] == 0.0 and carry["task.move_to_dispense"] is False
    # a key the file has wins over the record
    doc["params"]["needle"]["finite_capacity"] = True
    p = tmp_path / "params.json"
    p.write_text(json.dumps(doc))
    assert load_file(p)["needle.finite_capacity"] is True


@pytest.mark.parametrize("fmt", [0, PARAMS_FORMAT + 1, "two"])
def test_unknown_format_is_refused(tmp_path: Path, fmt: object) -> None:
    doc = json.loads((LEGACY / "setup1.params.json").read_text())
    doc["format"] = fmt
    p = tmp_path / "params.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="format"):
        load_file(p)


@pytest.mark.parametrize("schema", [-1, params_history.PARAMS_SCHEMA + 1, "9", True, None])
def test_unknown_schema_is_refused(tmp_path: Path, schema: object) -> None:
    doc = json.loads((LEGACY / "format2" / "setup1.params.json").read_text())
    doc["format"] = PARAMS_FORMAT
    doc["written_by"] = {"package": "9.9", "schema": schema}
    p = tmp_path / "params.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="written_by.schema"):
        load_file(p)


def test_a_row_recorded_after_the_fact_applies_only_to_older_writers() -> None:
    """``control.anti_windup_rounding`` (85776bb changed the anti-windup without a key; the key
    came later): a file of a writer before 85776bb (no key of schema >= 2) takes the old law,
    files written after it, which lack the key too, keep the new one."""
    from sandbox import params_history as H

    key = "control.anti_windup_rounding"
    assert H.ADDED[key]["until_schema"] == 2
    # 06fcf69's format-1 files (after 85776bb) and 8184bb3's: the new law, bit for bit above
    for f in (LEGACY / "setup1.params.json", LEGACY / "format1-8184bb3" / "setup1.params.json"):
        assert load_file(f)[key] is False
    # 8c9919a's (before 85776bb): the old law, which their bit-for-bit replay above needs
    for f in (LEGACY / "format1-8c9919a").glob("*.params.json"):
        assert load_file(f)[key] is True, f
    first = set(H.FORMATS[1]["values"]["*"])  # a writer with only the first writer's keys
    assert H.record(1, "setup1", None, first)[key] is True
    early = first | {"sim.interaction_cutoff_m"}  # schema 1: still before 85776bb
    assert H.record(1, "setup1", None, early)[key] is True
    assert H.record(1, "setup1", None, first | {"magnets.model"})[key] is False
    assert H.record(3, "setup1", 1)[key] is True and H.record(3, "setup1", 9)[key] is False
