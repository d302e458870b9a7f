"""Layout text -> a checked character grid: the grid rows, the settings after them,
rectangular rows of legend characters within the tables' size bounds, and a wall
border. Every problem raises one LayoutError naming the file, line and column."""

from __future__ import annotations

import numpy as np

from jaxtrust.kitchen.constants import Tile

MAX_CELLS = 1024  # height * width bound of the dense [cells, stations] tables
SETTINGS = {"reset_period": 100, "max_steps": 400, "chop_steps": 3}


class LayoutError(ValueError):
    """A layout that cannot be used, with the place of the problem."""

    def __init__(self, msg: str, source: str = "<string>", line=None, col=None):
        where = source
        if line is not None:
            where += f":{line}"
            if col is not None:
                where += f":{col}"
        super().__init__(f"{where}: {msg}")
        self.source, self.line, self.col = source, line, col


def parse_settings(lines, source, first_line, defaults=SETTINGS):
    out = dict(defaults)
    for k, raw in enumerate(lines):
        lineno = first_line + k
        text = raw.split(";", 1)[0].strip()
        if not text:
            continue
        sep = "=" if "=" in text else ":" if ":" in text else None
        if sep is None:
            raise LayoutError(
                f"expected 'key = value', got {text!r}", source, lineno, 1
            )
        key, val = (p.strip() for p in text.split(sep, 1))
        if key not in defaults:
            known = ", ".join(defaults)
            raise LayoutError(
                f"unknown setting {key!r} (known: {known})", source, lineno, 1
            )
        try:
            num = int(val)
        except ValueError:
            raise LayoutError(
                f"setting {key} needs an integer, got {val!r}",
                source,
                lineno,
                raw.index(val) + 1,
            ) from None
        if num <= 0:
            raise LayoutError(
                f"setting {key} must be positive, got {num}", source, lineno, 1
            )
        out[key] = num
    return out


def unique_cell(grid, ch, what, source, first) -> int:
    """Flat cell of the one `ch` in the grid; LayoutError if it is missing or
    repeated."""
    where = [(r, c) for r, row in enumerate(grid) for c, x in enumerate(row) if x == ch]
    if not where:
        raise LayoutError(f"missing {what}", source)
    if len(where) > 1:
        r, c = where[1]
        raise LayoutError(f"duplicated {what}", source, first + r, c + 1)
    return where[0][0] * len(grid[0]) + where[0][1]


def read_grid(text: str, source: str, legend: dict, settings: dict | None):
    """(grid rows, settings, 1-based line of the first row, tiles int32 [H, W]) of a
    layout text; `settings`: the allowed keys with their defaults (None: SETTINGS)."""
    all_lines = text.splitlines()
    skip = next((k for k, ln in enumerate(all_lines) if ln.strip()), len(all_lines))
    lines = all_lines[skip:]
    first = skip + 1  # 1-based line number of the first grid row
    grid, rest = [], []
    for k, line in enumerate(lines):
        if not line.strip():
            rest = lines[k + 1 :]
            break
        grid.append(line.rstrip())
    if not grid:
        raise LayoutError("no grid rows", source, 1)
    settings = {
        **SETTINGS,
        **parse_settings(
            rest,
            source,
            first + len(grid) + 1,
            SETTINGS if settings is None else settings,
        ),
    }
    width = len(grid[0])
    for r, row in enumerate(grid):
        if len(row) != width:
            raise LayoutError(
                f"ragged row: {len(row)} characters, the first row has {width}",
                source,
                first + r,
                min(len(row), width) + 1,
            )
        for c, ch in enumerate(row):
            if ch not in legend:
                raise LayoutError(
                    f"unknown character {ch!r} (legend: {''.join(legend)})",
                    source,
                    first + r,
                    c + 1,
                )
    height = len(grid)
    if height * width > MAX_CELLS or height < 3 or width < 3:
        raise LayoutError(
            f"grid {height}x{width} outside the tables' bounds "
            f"(3x3 up to {MAX_CELLS} cells)",
            source,
            first,
        )
    tiles = np.array([[legend[ch] for ch in row] for row in grid], np.int32)
    for r in range(height):
        for c in range(width):
            edge = r in (0, height - 1) or c in (0, width - 1)
            if edge and tiles[r, c] == Tile.FLOOR:
                raise LayoutError(
                    "no border: floor or a start on the grid's edge",
                    source,
                    first + r,
                    c + 1,
                )
    return grid, settings, first, tiles
