"""The docs stand alone and say what the code does (issue 14 row 7).

No document or docstring cites a file outside the repository (the reconstruction's
SPEC.md); every relative link resolves, anchors included; every test module a document
names exists; the parameter counts the documents state are the FCs' count.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SOURCES = [
    p
    for folder in ("firmware_model", "sitl", "gcs", "formation_cli", "tests", "benchmarks")
    for p in sorted((ROOT / folder).rglob("*"))
    if p.suffix in (".py", ".toml", ".xml") and p.name != "formation_dialect.py"
]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    inside = False
    found = set()
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            inside = not inside
        elif not inside and line.startswith("#"):
            found.add(_anchor(line.lstrip("#")))
    return found


def test_nothing_cites_the_specification_outside_the_repository() -> None:
    cited = [
        f"{p.relative_to(ROOT)}:{k}"
        for p in [*DOCS, *SOURCES]
        if p != Path(__file__)
        for k, line in enumerate(p.read_text().splitlines(), 1)
        if re.search(r"\bSPEC\b|SPEC\.md|shared/SPEC", line)
    ]
    assert cited == []


def _prose(path: Path) -> str:
    """The Markdown without code: fenced and indented blocks, inline code spans."""
    lines, inside = [], False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            inside = not inside
        elif not inside and not line.startswith("    "):
            lines.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(lines)


def test_every_relative_link_resolves_with_its_anchor() -> None:
    broken = []
    for doc in DOCS:
        for target in LINK.findall(_prose(doc)):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            file, _, anchor = target.partition("#")
            path = (doc.parent / file).resolve() if file else doc
            if not path.exists():
                broken.append(f"{doc.name}: {target}")
            elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
                broken.append(f"{doc.name}: {target} (no such section)")
    assert broken == []


def test_the_equations_section_covers_what_the_docs_link_to() -> None:
    anchors = _anchors(ROOT / "docs" / "control.md")
    for section in ("equations", "frames-and-kinematics", "the-path-function", "heading-law",
                    "usde", "arc-coordinate", "cooperative-arc-error", "speed-law",
                    "neighbour-prediction-and-event-trigger", "topology", "the-paper-scenario",
                    "gain-design-table-1", "where-the-paper-is-ambiguous"):  # fmt: skip
        assert section in anchors, section


def test_every_test_module_the_docs_name_exists() -> None:
    named = {name for doc in DOCS for name in re.findall(r"\b(test_\w+\.py)\b", doc.read_text())}
    assert named, "the docs name their tests"
    folders = (ROOT / "tests", ROOT / "formation_cli" / "examples")  # (the guide's examples)
    missing = sorted(n for n in named if not any((f / n).is_file() for f in folders))
    assert missing == []


def _parameter_count() -> int:
    from firmware_model.fc.fc_params import FC_PARAMS
    from firmware_model.params import CONTROL_PARAMS

    return len(CONTROL_PARAMS) + len(FC_PARAMS)


@pytest.mark.parametrize(
    "name", ["connecting.md", "fc_services.md", "operator.md", "parameters.md"]
)
def test_the_stated_parameter_counts_are_the_fcs(name: str) -> None:
    text = (ROOT / "docs" / name).read_text()
    counts = [int(n) for n in re.findall(r"\b(\d+) (?:parameters|params)\b", text)]
    counts += [int(n) for pair in re.findall(r"\bHave (\d+)/(\d+) params", text) for n in pair]
    counts += [int(n) for n in re.findall(r"\b\d+ of (\d+) differ", text)]
    assert counts, f"{name} states no parameter count"
    assert set(counts) == {_parameter_count()}, counts
