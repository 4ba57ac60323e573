"""Read the adequacy verdict a fit wrote into its files (docs/design.md §5.6), without loading the model.

``fit-valve`` writes ``fit.adequate`` (and ``fit.adequacy.reasons``) into the valve model JSON,
``fit-stage --json`` writes ``adequate`` at the top level of its summary, and the plant TOML
``fit-stage`` writes carries the comment lines ``# adequate = false`` and ``# inadequate: <reason>``
(comments, so every reader of the plant format passes over them). ``tune``, ``robustness`` and
``learn`` print :func:`warning` before any work.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path

__all__ = ["inadequacy", "warning"]

_PLANT_FLAG = re.compile(r"^#\s*adequate\s*=\s*false\s*$", re.MULTILINE)
_PLANT_REASON = re.compile(r"^#\s*inadequate:\s*(.+)$", re.MULTILINE)


def inadequacy(path: str | Path | None) -> str | None:
    """The first reason a file records for ``adequate = false`` ("" without one); None when it records none.

    Parameters
    ----------
    path : str or Path or None
        A valve model JSON, a fit-stage JSON or a plant TOML. A file that cannot be read is no
        verdict (its own reader reports it).
    """
    if path is None:
        return None
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError:
            return None
        if not isinstance(data, dict):
            return None
        rec = data.get("fit") if isinstance(data.get("fit"), dict) else data
        if rec.get("adequate") is not False:
            return None
        reasons = (rec.get("adequacy") or {}).get("reasons") if isinstance(rec.get("adequacy"), dict) else None
        return str(reasons[0]) if isinstance(reasons, list) and reasons else ""
    if not _PLANT_FLAG.search(text):
        return None
    m = _PLANT_REASON.search(text)
    return m.group(1).strip() if m else ""


def warning(paths: Iterable[str | Path | None]) -> str | None:
    """One warning line naming the first file whose model is inadequate, or None."""
    for path in paths:
        why = inadequacy(path)
        if why is not None:
            return (f"warning: {path}: the identified model is inadequate (adequate = false"
                    + (f": {why}" if why else "") + "); what is designed or predicted on it may not hold on the rig")
    return None
