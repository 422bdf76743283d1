"""The README's Layout table names every module, so a newcomer finds where each thing lives."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def layout_rows() -> list[tuple[str, set[str]]]:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not cells[0].startswith("`"):
            continue
        rows.append((cells[0].strip("`"), set(re.findall(r"`([^`]+)`", cells[1]))))
    return rows


def named(module: str, rows: list[tuple[str, set[str]]]) -> bool:
    for where, names in rows:
        if module == where:
            return True
        if where.endswith("/") and module.startswith(where) and module[len(where) :] in names:
            return True
    return False


def test_the_layout_table_names_every_module() -> None:
    rows = layout_rows()
    modules = [
        path.relative_to(ROOT).as_posix()
        for top in ("workflows", "server", "scrapelab")
        for path in sorted((ROOT / top).rglob("*.py"))
        if path.name != "__init__.py" and "versions" not in path.parts
    ]
    missing = [module for module in modules if not named(module, rows)]
    assert not missing, f"the README's Layout table does not name: {missing}"
    listed = [
        f"{where}{name}" for where, names in rows if where.endswith("/") for name in names if name.endswith(".py")
    ]
    stale = [path for path in listed if not (ROOT / path).exists()]
    assert not stale, f"the README's Layout table names modules that do not exist: {stale}"
