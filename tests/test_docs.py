"""Citations of docs/design.md and docs/arcos.md point at sections that exist.

The code, tests and README cite the documents as ``docs/arcos.md, "Framing"`` (a
section name in quotes after the file) or as Markdown links ``docs/design.md#key-space``; each
cited section must be a heading of that document. Documents that the repository does not hold
must not be cited at all (the design and ARCOS reference used to live outside it).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[1]
DOCS = {name: ROOT / "docs" / name for name in ("design.md", "arcos.md")}
_CITE = re.compile(r"docs/(design|arcos)\.md")
_LINK = re.compile(r"\((?:docs/)?(design|arcos)\.md#([a-z0-9-]+)\)")


def _sources() -> list[Path]:
    files = [ROOT / "README.md", *DOCS.values()]
    for folder in ("src", "tests"):
        files.extend(p for p in (ROOT / folder).rglob("*.py") if p.is_file())
    return files


def _headings(doc: Path) -> list[str]:
    return [
        line.lstrip("#").strip()
        for line in doc.read_text(encoding="utf-8").splitlines()
        if re.match(r"#{2,4} ", line)
    ]


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^a-z0-9 -]", "", heading.lower()).replace(" ", "-")


def test_documents_exist_with_sections():
    for name, doc in DOCS.items():
        assert doc.is_file(), f"docs/{name} is missing"
        assert len(_headings(doc)) >= 5, f"docs/{name} has almost no sections"


def test_cited_sections_exist():
    problems = []
    cited = 0
    for path in _sources():
        text = path.read_text(encoding="utf-8")
        for match in _CITE.finditer(text):
            cited += 1
            # The section, if any, is the first quoted name right after the file, possibly on
            # the next comment line: '(docs/arcos.md,\n# "CONFIG reply")'.
            window = re.sub(r"\n\s*#?\s*", " ", text[match.end() : match.end() + 80])
            section = re.match(r"[^\")]{0,40}\"([^\"]+)\"", window)
            doc = DOCS[f"{match.group(1)}.md"]
            if section and section.group(1) not in _headings(doc):
                line = text.count("\n", 0, match.start()) + 1
                problems.append(
                    f"{path.relative_to(ROOT)}:{line}: no section "
                    f"{section.group(1)!r} in docs/{doc.name}"
                )
        for match in _LINK.finditer(text):
            doc = DOCS[f"{match.group(1)}.md"]
            if match.group(2) not in {_slug(h) for h in _headings(doc)}:
                line = text.count("\n", 0, match.start()) + 1
                problems.append(
                    f"{path.relative_to(ROOT)}:{line}: no anchor "
                    f"#{match.group(2)} in docs/{doc.name}"
                )
    assert cited >= 10, f"only {cited} citations found: the pattern no longer matches them"
    assert not problems, "\n".join(problems)


def test_no_citation_of_documents_outside_the_repository():
    stale = re.compile(r"shared/DESIGN\.md|shared/reference/|DESIGN\.md")
    found = [
        f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}"
        for path in _sources()
        for text in [path.read_text(encoding="utf-8")]
        for m in stale.finditer(text)
        if path != Path(__file__).resolve()
    ]
    assert not found, "\n".join(found)
