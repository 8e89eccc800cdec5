"""The house's own rules, checked on the source: each class name is defined once in diffav
(two classes of one name make every import of it a question of which one)."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import diffav

ROOT = Path(diffav.__file__).parent


def class_definitions(root: Path) -> dict[str, list[str]]:
    """{class name: ["path:line", ...]} of every class statement under ``root`` (nested ones too)."""
    found: dict[str, list[str]] = defaultdict(list)
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef):
                found[node.name].append(f"{path.relative_to(root.parent)}:{node.lineno}")
    return found


def test_class_definitions_finds_a_name_defined_twice(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("class Config:\n    pass\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    class Config:\n        pass\n")
    assert class_definitions(pkg)["Config"] == ["pkg/a.py:1", "pkg/sub/b.py:2"]


def test_no_class_name_is_defined_twice():
    twice = {name: where for name, where in class_definitions(ROOT).items() if len(where) > 1}
    assert not twice, f"classes defined twice under one name: {twice}"
