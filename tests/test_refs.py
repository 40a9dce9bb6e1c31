"""Every document, file or section a user is pointed to exists inside the repository.

A user reads the README, the docs, the bundled fixtures (the params YAML cites the protocol
reference field by field) and what the programs print or write (e.g. the params file
``p3dx calibrate`` writes). A citation there that resolves only on the machine it was written on
("PROTOCOL.md 6.2" with no such file in the clone) is a dead end, so: every ``*.md`` named must
be a repository path, every cited section of it must be a heading there, and every path that
starts with one of the repository's top-level folders must exist.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from p3dx.params import builtin_params, format_params_yaml

ROOT = Path(__file__).resolve().parent.parent
TOP = ("p3dx", "control", "tools", "fixtures", "tests", "docs")

# `docs/PROTOCOL.md 6.2`, `NOTES.md`, `docs/paper-NOTES.md's` — with the section that follows.
MD_REF = re.compile(r"(?<![\w/.-])((?:[\w.-]+/)*[\w.-]+\.md)\b(?: (\d+(?:\.\d+)?)\b)?")
# `fixtures/fleet/r1.yaml`, `control/latency.py`, `fixtures/missions/` (not `p3dx/<robot>/x`).
PATH_REF = re.compile(r"(?<![\w/.<-])((?:" + "|".join(TOP) + r")/(?:[\w.-]+/)*[\w.-]*)")


def _user_texts() -> list[tuple[str, str]]:
    """(where, text) of everything a user reads, docstrings (developer text) excluded."""
    texts = [("README.md", (ROOT / "README.md").read_text(encoding="utf-8"))]
    texts += [(str(p.relative_to(ROOT)), p.read_text(encoding="utf-8"))
              for p in sorted((ROOT / "docs").glob("*.md"))]
    for p in sorted((ROOT / "fixtures").rglob("*")):
        if p.suffix in (".yaml", ".p", ".md"):
            texts.append((str(p.relative_to(ROOT)), p.read_text(encoding="utf-8")))
    for name in ("p3dx", "p3dx-sh"):  # what params_to_yaml writes, as `calibrate` does
        texts.append((f"format_params_yaml({name})", format_params_yaml(builtin_params(name))))
    for folder in ("p3dx", "control", "tools"):
        for p in sorted((ROOT / folder).rglob("*.py")):
            texts += [(f"{p.relative_to(ROOT)}:{line}", s) for line, s in _emitted_strings(p)]
    return texts


def _emitted_strings(path: Path) -> list[tuple[int, str]]:
    """String literals of a module that are not docstrings: messages, help, written files."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docstrings: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
    return [(n.lineno, n.value) for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docstrings]


def _headings(md: Path) -> set[str]:
    """Section numbers of a Markdown file's headings (`### 6.2 Pioneer …` → 6.2, `## 6.` → 6)."""
    out = set()
    for line in md.read_text(encoding="utf-8").splitlines():
        if m := re.match(r"#+\s+(\d+(?:\.\d+)*)\.?\s", line):
            out.add(m.group(1))
    return out


def _broken_refs(where: str, text: str) -> list[str]:
    bad = []
    for m in MD_REF.finditer(text):
        target, section = ROOT / m.group(1), m.group(2)
        if not target.is_file():
            bad.append(f"{where}: cites {m.group(1)!r}, which is not a file of the repository")
        elif section and section not in _headings(target):
            bad.append(f"{where}: cites section {section} of {m.group(1)}, which has no such "
                       "heading")
    for m in PATH_REF.finditer(text):
        path = m.group(1).rstrip(".,;:)")
        if "*" in path or "<" in path or "{" in path:
            continue
        if path.startswith("p3dx/") and not re.search(r"\.\w+$", path):
            continue  # a Zenoh key expression (`p3dx/<fleet>/<robot>/state`), not a file
        if not (ROOT / path).exists():
            bad.append(f"{where}: names {path!r}, which does not exist in the repository")
    return bad


def test_every_cited_file_and_section_exists() -> None:
    bad = [msg for where, text in _user_texts() for msg in _broken_refs(where, text)]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("text, expected", [
    ("ARIA values: PROTOCOL.md 6.2 (built-in)", "'PROTOCOL.md', which is not a file"),
    ("see docs/PROTOCOL.md 6.9", "section 6.9 of docs/PROTOCOL.md"),
    ("the lag of NOTES.md (≈ 65 mm)", "'NOTES.md', which is not a file"),
    ("`fixtures/fleet/r9.yaml` documents", "'fixtures/fleet/r9.yaml', which does not exist"),
])
def test_the_check_catches_a_dead_reference(text: str, expected: str) -> None:
    # The checker itself must see what the issue reported (a vacuous scan would pass anything).
    assert any(expected in msg for msg in _broken_refs("x", text))


@pytest.mark.parametrize("text", [
    "ARIA values: docs/PROTOCOL.md 6.2, 4.4 #1", "`docs/paper-NOTES.md`'s rho",
    "`fixtures/fleet/r1.yaml` documents every field", "see `fixtures/missions/`",
])
def test_the_check_accepts_a_live_reference(text: str) -> None:
    assert _broken_refs("x", text) == []
