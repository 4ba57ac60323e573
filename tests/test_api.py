"""The public API: every name ``pneuid`` lists resolves, and the README's Python example runs on ``import pneuid`` alone."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

import pneuid

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves() -> None:
    for name in pneuid.__all__:
        assert getattr(pneuid, name) is not None, name
    with pytest.raises(AttributeError):
        pneuid.no_such_name  # noqa: B018


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    code = re.search(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    assert code.lstrip().startswith("import pneuid\n") and "from pneuid" not in code
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "controller.toml").is_file() and os.path.getsize(tmp_path / "valve.json") > 0
