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
    assert os.path.getsize(tmp_path / "valve.json") > 0
    assert (tmp_path / "plots" / "scan.png").stat().st_size > 0
    # the controller file names the fitted valve model written beside it, and runs from the file alone
    spec = pneuid.load_controller(tmp_path / "controller.toml")
    assert spec.valve_model == "controller.valve.json"
    assert pneuid.load_valve(tmp_path / "controller.valve.json").to_dict()["delay"] == \
        pneuid.load_valve(tmp_path / "valve.json").to_dict()["delay"]
    ctrl = pneuid.controller_for(spec, pneuid.load_plant(), tmp_path / "controller.toml")
    assert type(ctrl).__name__ == "CascadeController"
