"""The import graph of diffav, measured: levels, imports that run back up, and cycles.

Every import counts, function-local ones too (grimp reads them all). The units are diffav's
direct children (packages and modules) plus the subpackages of diffav.data; a unit's level is
the length of the longest chain of units it imports (0: imports no other unit), computed on
the graph with its cycles collapsed. An "upward" import is one that closes a cycle between
units. Run: python tools/import_graph.py [--modules]  (--modules also lists module cycles).
"""

from __future__ import annotations

import argparse
import sys

import grimp

SPLIT = ("diffav.data",)  # packages whose subpackages are units of their own


def unit_of(module: str, units: set[str]) -> str:
    parts = module.split(".")
    for n in (3, 2):
        if ".".join(parts[:n]) in units:
            return ".".join(parts[:n])
    return module


def units_of(graph) -> set[str]:
    out = set()
    for m in graph.modules:
        parts = m.split(".")
        if len(parts) < 2:
            out.add(m)
            continue
        top = ".".join(parts[:2])
        if top in SPLIT and len(parts) >= 3:
            out.add(".".join(parts[:3]))
        else:
            out.add(top)
    return out


def sccs(nodes, edges) -> list[list[str]]:
    """Tarjan's strongly connected components; edges: {node: set(node)}."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modules", action="store_true", help="also list the module-level cycles")
    args = ap.parse_args()
    graph = grimp.build_graph("diffav", include_external_packages=False)
    units = units_of(graph)
    # Importing a package runs its __init__, so parent -> child edges are not dependencies between
    # units; only edges between different units count.
    uedges: dict[str, set[str]] = {u: set() for u in units}
    detail: dict[tuple[str, str], list[str]] = {}
    n_imports = 0
    for m in graph.modules:
        for imported in graph.find_modules_directly_imported_by(m):
            n_imports += 1
            a, b = unit_of(m, units), unit_of(imported, units)
            if a != b:
                uedges[a].add(b)
                detail.setdefault((a, b), []).append(f"{m} -> {imported}")
    comps = sccs(units, uedges)
    comp_of = {u: i for i, c in enumerate(comps) for u in c}
    cyc_units = [c for c in comps if len(c) > 1]
    # levels on the condensation
    cedges = {i: {comp_of[b] for a in c for b in uedges[a]} - {i} for i, c in enumerate(comps)}
    level: dict[int, int] = {}

    def lev(i):
        if i not in level:
            level[i] = 1 + max((lev(j) for j in cedges[i]), default=-1)
        return level[i]

    for i in cedges:
        lev(i)
    print(f"units: {len(units)}, module-to-module imports: {n_imports}, levels: {max(level.values()) + 1}")
    for i in sorted(level, key=lambda i: (level[i], comps[i])):
        print(f"  level {level[i]}: {', '.join(comps[i])}")
    print(f"cycles between units: {len(cyc_units)}")
    for c in cyc_units:
        print("  " + " <-> ".join(c))
        for a in c:
            for b in sorted(uedges[a] & set(c)):
                print(f"    {a} -> {b}: " + "; ".join(sorted(detail[(a, b)])[:6]))
    mod_edges = {m: set(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    mod_cycles = [c for c in sccs(graph.modules, mod_edges) if len(c) > 1]
    # A package's __init__ re-exporting its modules while a module imports the package is not a
    # cycle anyone has to untangle; leave out components made only of one package and its children.
    real = [c for c in mod_cycles if not all(x.startswith(min(c, key=len) + ".") or x == min(c, key=len) for x in c)]
    print(f"module cycles (beyond package __init__ re-exports): {len(real)}")
    if args.modules:
        for c in real:
            print("  " + ", ".join(c))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
