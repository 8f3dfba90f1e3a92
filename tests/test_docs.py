"""The README and docs: one measured runtime per command, the same in ``--help``; no reference to a file
outside the repository; the README's ten-line example does what it says."""

import re
from pathlib import Path

import numpy as np
import pytest

from hireps.cli import SPECS, main

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_every_command_says_its_runtime_and_the_readme_and_docs_say_the_same(capsys):
    readme, docs = (ROOT / "README.md").read_text(), (ROOT / "docs" / "experiments.md").read_text()
    listings = []
    for argv in (["--help"], ["reproduce", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        listings.append(" ".join(capsys.readouterr().out.split()))
    for spec in SPECS:
        assert f"({spec.runtime} on 2 cores)" in " ".join(listings), spec.command
        for text in (readme, docs):
            (row,) = [x for x in text.splitlines() if x.startswith(f"| `hireps {spec.command}` |")]
            assert row.endswith(f"| {spec.runtime} |"), (spec.command, row)


def test_no_document_cites_a_file_outside_the_repository():
    """Before, docs/tasks.md cited NOTES.md and docs/algorithm.md a shared/research file."""
    for doc in DOCS:
        text = doc.read_text()
        assert "NOTES.md" not in text and "shared/research" not in text and "/work/" not in text, doc.name
        for ref in re.findall(r"`([\w./-]+\.md)`", text):  # every document it names exists here
            assert any((base / ref).is_file() for base in (ROOT, ROOT / "docs")), (doc.name, ref)


def test_the_readme_example_finds_the_four_peaks():
    block = (ROOT / "README.md").read_text().split("## VersatileHiREPS in ten lines")[1]
    code = block.split("```python\n")[1].split("```")[0]
    assert len(code.strip().splitlines()) <= 10
    namespace: dict[str, object] = {"print": lambda *args: None}
    exec(compile(code, "README.md", "exec"), namespace)
    solutions = np.asarray(namespace["opt"].solutions_)  # type: ignore[attr-defined]
    peaks = np.asarray(namespace["peaks"])
    assert len(solutions) == 4 and np.abs(np.sort(solutions, axis=0) - np.sort(peaks, axis=0)).max() < 1e-3
