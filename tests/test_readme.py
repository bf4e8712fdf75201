"""The README's Python example runs as written (from the repository root)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_example_runs(monkeypatch):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1 and len(blocks[0].strip().splitlines()) <= 12
    monkeypatch.chdir(ROOT)
    scope: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)
    assert len(scope["stamps"]) == 300 and scope["poses"].shape == (300, 3)


def test_docs_and_specs_find_data_through_objectmap_data():
    """The README, docs, shipped sweep specs and bench scripts name the public
    datasets through $OBJECTMAP_DATA, never a path next to one checkout."""
    files = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md"), *(ROOT / "configs").rglob("*.yaml"),
             *(ROOT / "bench").glob("*.py"), *(ROOT / "bench").glob("*.md")]
    offending = [f"{p.relative_to(ROOT)}:{n}" for p in files
                 for n, line in enumerate(p.read_text().splitlines(), 1)
                 if re.search(r"\.\./shared|/work/shared|/tmp/\S*\.bag\b", line)]
    assert offending == []
    assert "OBJECTMAP_DATA" in (ROOT / "README.md").read_text()
