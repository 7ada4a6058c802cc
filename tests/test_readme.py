"""The README's Python snippets run as written (in a temporary folder)."""
import os
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _snippets():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_snippets_and_two_commands():
    text = README.read_text()
    assert "python3 dev.py demo" in text and "python3 dev.py test" in text
    assert len(_snippets()) >= 2


def test_readme_snippets_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ns = {}
    for code in _snippets():
        exec(compile(code, str(README), "exec"), ns)
    assert (tmp_path / "energy.png").stat().st_size > 1000
