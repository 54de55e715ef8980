"""The repository documents itself: every document a docstring cites is in ``docs/``."""

import re
from pathlib import Path

#: the repository (the docs are not installed with the package, so read the source tree)
REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "ksztri_infer"
#: the layers whose docstrings must cite docs/ rather than the external notes
OWN = ["flatsky", "sky", "preprocess", "commands", "config.py", "cli.py", "seeding.py",
       "conventions.py", "seds.py", "instruments.py", "profiles.py"]


def _sources(paths):
    for p in paths:
        p = PKG / p
        yield from ([p] if p.is_file() else sorted(p.rglob("*.py")))


def test_every_cited_document_exists():
    cited = set()
    for path in list(PKG.rglob("*.py")) + list((REPO / "benchmarks").rglob("*.py")):
        cited |= set(re.findall(r"docs/[A-Za-z0-9_]+\.md", path.read_text()))
    assert cited, "no docstring cites docs/"
    missing = sorted(c for c in cited if not (REPO / c).is_file())
    assert not missing, missing


def test_no_citation_of_notes_outside_the_repository():
    bad = []
    packages = ["measure", "foregrounds", "forecast", "demo", "inference", "estimator", "theory",
                "parallel.py"]
    for path in [*_sources(OWN), *_sources(packages),
                 *sorted((REPO / "benchmarks").rglob("*.py"))]:
        text = path.read_text()
        if "SCIENCE.md" in text or "DESIGN.md" in text or "reference/0" in text:
            bad.append(str(path.relative_to(REPO)))
    assert not bad, bad


def test_docs_sections_cited_by_name_exist():
    # docstrings cite sections as ``docs/x.md`` ("Section"): the heading must be there
    n = 0
    for path in PKG.rglob("*.py"):
        for doc, section in re.findall(r'(docs/[a-z_]+\.md)``?,? ?\(?"([^"]+)"', path.read_text()):
            if not (REPO / doc).is_file():
                continue
            headings = [re.sub(r"^\d+\.\s*", "", h.lstrip("#").strip())
                        for h in (REPO / doc).read_text().splitlines() if h.startswith("#")]
            assert any(h.startswith(section) for h in headings), (path.name, doc, section)
            n += 1
    assert n >= 5
