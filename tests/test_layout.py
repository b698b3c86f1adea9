"""The house rules of the code base, checked on the source: the README's layout names every module,
modules and functions stay small, and no module reaches into another module's private names."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planemesh", "gsplane_train", "cli")
SOURCES = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _layout_section() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return text[text.index("## Layout") :]


def test_readme_layout_names_every_module_in_data_flow_order():
    layout = _layout_section()
    named = set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)/?`", layout))
    missing = [str(p.relative_to(ROOT)) for p in SOURCES if p.stem != "__init__" and p.stem not in named]
    assert not missing, f"README layout does not name: {missing}"
    for pkg in ("refine", "support", "synth", "native"):
        assert f"`{pkg}/`" in layout
    # refine's stages in the order data flows through them
    stages = ["assign", "regions", "patch_queue", "retriangulate", "guards", "snapping", "stitch", "seams", "concise"]
    stages += ["flips", "result", "pipeline"]
    where = [layout.index(f"`{m}`") for m in stages]
    assert where == sorted(where), "the layout lists refine's stages out of order"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_and_functions_stay_small(path):
    text = path.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 600, f"{path.name}: over 600 lines"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert node.end_lineno - node.lineno + 1 <= 100, f"{path.name}:{node.name} is over 100 lines"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_names_across_modules(path):
    """``from x import _name`` between our modules is refused (a private helper another module needs
    gets a public, package-internal name in one home); private modules of our other packages too."""
    own_pkg = path.relative_to(ROOT).parts[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if not isinstance(node, ast.ImportFrom):
            continue
        module = node.module or ""
        ours = node.level > 0 or module.split(".")[0] in ("planemesh", "gsplane_train", "gsplane_cli")
        if not ours:
            continue
        own_private_module = path.name == "__init__.py" and node.level == 1 and node.module is None
        for alias in node.names:
            if own_private_module:  # a package's own private module (planemesh.native's compiled _kernels)
                continue
            assert not (alias.name.startswith("_") and not alias.name.startswith("__")), (
                f"{path.name}: from {'.' * node.level}{module} import {alias.name}"
            )
        top = module.split(".")[0]
        if node.level == 0 and top != own_pkg:
            assert not any(part.startswith("_") for part in module.split(".")), f"{path.name}: imports {module}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_docstrings_are_in_numpy_style(path):
    """One docstring style in both packages: numpy's section headers (``Parameters`` over a rule), not
    Google's (``Args:``)."""
    google = re.compile(r"^\s+(Args|Arguments|Returns|Raises|Attributes|Yields|Examples|Example|Note):\s*$", re.M)
    found = google.findall(path.read_text(encoding="utf-8"))
    assert not found, f"{path.name}: Google-style sections {sorted(set(found))}"


def test_the_project_speaks_only_of_itself():
    """No process words in what a user reads: the README, BENCHMARKS.md, the packages and bench/ name no
    work session and no issue number (history lives in git)."""
    texts = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *SOURCES, *sorted((ROOT / "bench").glob("*.py"))]
    texts += sorted((ROOT / "planemesh" / "native").glob("*.[ch]")) + sorted(
        (ROOT / "planemesh" / "native").glob("*.pyx")
    )
    words = re.compile(r"\bsessions?\b|\bissues?\b", re.I)
    hits = [
        f"{p.relative_to(ROOT)}:{n}: {line.strip()[:80]}"
        for p in texts
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if words.search(line)
    ]
    assert not hits, "\n".join(hits[:20])
