"""The core's size and coupling figures of issue 26, measured from the source tree.

``python -m benchmarks.core_metrics [--json]`` prints:

* the largest modules (lines) and classes (lines and methods; a class's mixins counted in);
* import cycles counting every import, function-level ones too (``if TYPE_CHECKING:`` imports
  excluded, as the layer contracts do): the strongly connected components of the module graph;
* private cross-object accesses: ``x._name`` where ``x`` is not ``self``/``cls`` (reading
  another object's private attribute), per package;
* copies of named formulas (each should be written once).

Static analysis only (``ast``); nothing is imported.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sandbox", "hardware")

# formula -> regex of a line that writes it out (rather than calling its one definition)
FORMULAS = {
    "magnet on-axis field mu0 m / (4 pi r^3)": re.compile(
        r"MU0\s*\*\s*[\w\.\[\]]*mom\w*[\w\.\[\]]*\s*/\s*\(\s*4(\.0)?\s*\*\s*(math|np)\.pi\s*\*"
    ),
    "R_MIN_M definitions": re.compile(r"^\s*R_MIN_M\s*[:=]"),
    "float-vector helper (_as1/_vec/as_vector)": re.compile(r"^\s*def (_as1|_vec|as_vector)\b"),
}


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            rel = p.relative_to(ROOT).with_suffix("")
            name = ".".join(rel.parts)
            out[name[: -len(".__init__")] if name.endswith(".__init__") else name] = p
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    ids: set[int] = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            ids.update(id(m) for b in n.body for m in ast.walk(b))
    return ids


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = defaultdict(set)
    for name, p in mods.items():
        tree = ast.parse(p.read_text())
        skip = _type_checking_nodes(tree)
        is_pkg = p.name == "__init__.py"
        for n in ast.walk(tree):
            if id(n) in skip or not isinstance(n, ast.Import | ast.ImportFrom):
                continue
            targets = []
            if isinstance(n, ast.ImportFrom):
                base = n.module or ""
                if n.level:
                    parts = name.split(".")[: None if is_pkg else -1]
                    parts = parts[: len(parts) - (n.level - 1)]
                    base = ".".join([*parts, base] if base else parts)
                # `from pkg import mod` imports pkg.mod (and runs pkg/__init__, which every
                # import of pkg.x does: not an edge); `from pkg import name` imports pkg
                subs = [f"{base}.{a.name}" for a in n.names]
                targets = [t for t in subs if t in mods] or [base]
                if len(targets) < len(subs):
                    targets.append(base)
            else:
                targets = [a.name for a in n.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges[name].add(t)
    return edges


def cycles(mods: dict[str, Path], edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in mods:
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return sorted(out, key=len, reverse=True)


def classes(mods: dict[str, Path]) -> list[dict[str, object]]:
    """Every class with its lines and methods, its in-tree bases' counted in (mixins)."""
    found: dict[str, tuple[ast.ClassDef, str]] = {}
    for name, p in mods.items():
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.ClassDef):
                found.setdefault(n.name, (n, name))

    def own(c: ast.ClassDef) -> tuple[int, int]:
        meth = sum(isinstance(b, ast.FunctionDef | ast.AsyncFunctionDef) for b in c.body)
        return (c.end_lineno or c.lineno) - c.lineno + 1, meth

    rows = []
    for cname, (c, mod) in found.items():
        seen, todo = {cname}, [c]
        lines = meths = 0
        while todo:
            k = todo.pop()
            a, b = own(k)
            lines, meths = lines + a, meths + b
            for base in k.bases:
                bn = ast.unparse(base).rpartition(".")[2]
                if bn in found and bn not in seen and bn not in ("Protocol", "object"):
                    seen.add(bn)
                    todo.append(found[bn][0])
        rows.append({"class": f"{mod}.{cname}", "lines": lines, "methods": meths,
                     "parts": len(seen)})
    return sorted(rows, key=lambda r: (r["lines"], r["methods"]), reverse=True)


def private_accesses(mods: dict[str, Path]) -> dict[str, int]:
    """``obj._attr`` where ``obj`` is a name other than self/cls (dunder names excluded)."""
    per: dict[str, int] = defaultdict(int)
    for name, p in mods.items():
        for n in ast.walk(ast.parse(p.read_text())):
            if (isinstance(n, ast.Attribute) and n.attr.startswith("_")
                    and not n.attr.startswith("__") and isinstance(n.value, ast.Name)
                    and n.value.id not in ("self", "cls")):
                per[".".join(name.split(".")[:2])] += 1
    return dict(sorted(per.items(), key=lambda kv: -kv[1]))


def formula_copies(mods: dict[str, Path]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {k: [] for k in FORMULAS}
    for p in mods.values():
        for i, line in enumerate(p.read_text().splitlines(), 1):
            for k, rx in FORMULAS.items():
                if rx.search(line):
                    out[k].append(f"{p.relative_to(ROOT)}:{i}")
    return out


def measure() -> dict[str, object]:
    mods = modules()
    lines = sorted(((len(p.read_text().splitlines()), str(p.relative_to(ROOT)))
                    for p in mods.values()), reverse=True)
    cyc = cycles(mods, import_graph(mods))
    return {
        "modules": len(mods),
        "largest_modules": [{"module": m, "lines": n} for n, m in lines[:5]],
        "largest_classes": classes(mods)[:5],
        "import_cycles": [len(c) for c in cyc],
        "largest_cycle": cyc[0] if cyc else [],
        "private_cross_object_accesses": private_accesses(mods),
        "formula_copies": formula_copies(mods),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(argv)
    m = measure()
    if args.json:
        print(json.dumps(m, indent=1))
        return 0
    print(f"{m['modules']} modules")
    for r in m["largest_modules"]:  # type: ignore[attr-defined]
        print(f"  module {r['module']}: {r['lines']} lines")
    for r in m["largest_classes"]:  # type: ignore[attr-defined]
        print(f"  class {r['class']}: {r['lines']} lines, {r['methods']} methods "
              f"({r['parts']} class(es) with its in-tree bases)")
    print(f"import cycles (modules in each): {m['import_cycles']}")
    if m["largest_cycle"]:
        print(f"  largest: {', '.join(m['largest_cycle'])}")  # type: ignore[arg-type]
    print("private attributes of other objects read or written (x._name, x not self):")
    for k, v in m["private_cross_object_accesses"].items():  # type: ignore[attr-defined]
        print(f"  {k}: {v}")
    for k, v in m["formula_copies"].items():  # type: ignore[attr-defined]
        print(f"{k}: {len(v)}" + (f" ({', '.join(v)})" if v else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
