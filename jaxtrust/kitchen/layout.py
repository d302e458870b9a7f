"""Layout text -> validated, compiled Layout (numpy arrays and shortest-path tables).

A layout file holds the grid rows, optionally followed by a blank line and
``key = value`` settings. Every problem raises one LayoutError naming the file, line
and column. ``python -m jaxtrust.kitchen.layout PATH`` checks a file for its author.
``parse`` takes the kitchen's legend by default; another game (the coin game) passes
its own legend, required tiles, settings and marks (characters that must appear once).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from pathlib import Path

import numpy as np

from jaxtrust.kitchen import tables
from jaxtrust.kitchen.constants import CHAR_OF_TILE, START_CHARS, TILE_CHARS, Tile
from jaxtrust.kitchen.grid import (
    LayoutError,
    read_grid,
    unique_cell,
)

LAYOUT_DIR = Path(__file__).resolve().parents[1] / "layouts"
PAPER_LAYOUTS = (
    "resource_asymmetry",
    "divided_room",
    "resource_asymmetry_easy",
    "divided_room_easy",
)
MAX_STATIONS = 128
MAX_SLOTS = 8  # counters + cutting boards: fixed observation slots
MAX_AVOID = 8_000_000  # cells^2 * stations entries of the route-around table
REQUIRED = (Tile.LETTUCE, Tile.PLATES, Tile.BOARD, Tile.DELIVERY)
HOLDERS = (Tile.COUNTER, Tile.BOARD)  # tiles that hold one item


@dataclasses.dataclass(frozen=True)
class Layout:
    """A compiled layout: static numpy arrays, built once on the host."""

    name: str
    rows: tuple[str, ...]
    tiles: np.ndarray  # int32 [H, W] Tile
    starts: np.ndarray  # int32 [2] flat cell of agent 0 ('A') and agent 1 ('H')
    station_cells: np.ndarray  # int32 [S] flat cells of interactable tiles
    station_tiles: np.ndarray  # int32 [S]
    reach: np.ndarray  # bool [2, S] agent i can stand next to station s
    reach_cells: np.ndarray  # bool [2, H*W] floor cells agent i can walk to
    slots: np.ndarray  # int32 [MAX_SLOTS] station index of counters/boards, -1 pad
    nbr: np.ndarray  # int32 [H*W, 4]
    dist: np.ndarray  # int32 [H*W, S]
    step1: np.ndarray  # int32 [H*W, S]
    step2: np.ndarray  # int32 [H*W, S]
    # int32 [H*W, H*W, S] next cell around an agent standing on a cell
    avoid: np.ndarray
    reset_period: int
    max_steps: int
    chop_steps: int
    marks: dict = dataclasses.field(default_factory=dict)  # mark char -> flat cell
    first_line: int = 1  # file line of the first grid row (for LayoutErrors of a cell)

    @property
    def height(self) -> int:
        return self.tiles.shape[0]

    @property
    def width(self) -> int:
        return self.tiles.shape[1]

    @property
    def walk(self) -> np.ndarray:
        return self.tiles == Tile.FLOOR

    @property
    def shared(self) -> np.ndarray:
        """bool [S]: stations both agents can reach (where passing happens)."""
        return self.reach[0] & self.reach[1]


def parse(
    text: str,
    source: str = "<string>",
    name: str | None = None,
    *,
    legend: dict | None = None,
    required=REQUIRED,
    settings: dict | None = None,
    marks: dict | None = None,
) -> Layout:
    """Parse and validate layout text; raise LayoutError on any problem.

    legend (char -> Tile, default the kitchen's TILE_CHARS), required tiles and
    settings (allowed keys with their defaults, default SETTINGS; kitchen settings a
    game does not list keep their defaults) describe the game. marks (char ->
    description) are characters that must appear exactly once, on a cell both agents
    can walk to; their flat cells land in Layout.marks.
    """
    legend = TILE_CHARS if legend is None else legend
    marks = marks or {}
    grid, settings, first, tiles = read_grid(text, source, legend, settings)
    height, width = tiles.shape
    starts = []
    for ch, agent in sorted(START_CHARS.items(), key=lambda kv: kv[1]):
        role = "trustor" if agent == 0 else "partner"
        starts.append(
            unique_cell(grid, ch, f"start {ch!r} of the {role}", source, first)
        )
    mark_cells = {
        ch: unique_cell(grid, ch, f"{what} {ch!r}", source, first)
        for ch, what in marks.items()
    }
    walk = tiles == Tile.FLOOR
    flat = tiles.reshape(-1)
    station_cells = np.array(
        [
            i
            for i in range(flat.size)
            if flat[i] not in (Tile.FLOOR, Tile.WALL)
            and tables.adjacent_walkable(walk, i)
        ],
        np.int32,
    )
    if len(station_cells) > MAX_STATIONS:
        raise LayoutError(
            f"{len(station_cells)} interactable tiles, at most {MAX_STATIONS}", source
        )
    station_tiles = flat[station_cells] if len(station_cells) else np.zeros(0, np.int32)
    reach_cells = np.stack([tables.bfs_from(walk, [s]) < tables.INF for s in starts])
    reach = np.array(
        [
            [
                any(
                    reach_cells[a, m] for m in tables.adjacent_walkable(walk, int(cell))
                )
                for cell in station_cells
            ]
            for a in range(2)
        ],
        bool,
    ).reshape(2, -1)
    for ch, cell in mark_cells.items():
        for agent, role in enumerate(("trustor", "partner")):
            if not reach_cells[agent, cell]:
                r, c = divmod(cell, width)
                raise LayoutError(
                    f"{marks[ch]} {ch!r} cannot be reached by the {role}",
                    source,
                    first + r,
                    c + 1,
                )
    for tile in required:
        cells = np.flatnonzero(flat == tile)
        ch = CHAR_OF_TILE[tile]
        if cells.size == 0:
            raise LayoutError(
                f"required tile {ch!r} ({tile.name.lower()}) is missing", source
            )
        ok = [
            s
            for s, cell in enumerate(station_cells)
            if station_tiles[s] == tile and reach[:, s].any()
        ]
        if not ok:
            r, c = divmod(int(cells[0]), width)
            raise LayoutError(
                f"required tile {ch!r} ({tile.name.lower()}) cannot be reached "
                "by either agent",
                source,
                first + r,
                c + 1,
            )
    holders = [s for s in range(len(station_cells)) if station_tiles[s] in HOLDERS]
    if len(holders) > MAX_SLOTS:
        cell = station_cells[holders[MAX_SLOTS]]
        r, c = divmod(int(cell), width)
        raise LayoutError(
            f"{len(holders)} counters and cutting boards next to floor, the "
            f"observation has {MAX_SLOTS} slots",
            source,
            first + r,
            c + 1,
        )
    slots = np.full(MAX_SLOTS, -1, np.int32)
    slots[: len(holders)] = holders
    nbr = tables.neighbours(walk)
    dist, step1, step2 = tables.station_tables(walk, station_cells, nbr)
    if walk.size**2 * len(station_cells) > MAX_AVOID:
        raise LayoutError(
            f"grid {height}x{width} with {len(station_cells)} stations is too "
            f"large for the routing tables ({MAX_AVOID:,} entries at most)",
            source,
            first,
        )
    avoid = tables.avoid_tables(walk, station_cells, step1)
    return Layout(
        name=name or Path(source).stem,
        rows=tuple(grid),
        tiles=tiles,
        starts=np.array(starts, np.int32),
        station_cells=station_cells,
        station_tiles=station_tiles.astype(np.int32),
        reach=reach,
        reach_cells=reach_cells,
        slots=slots,
        nbr=nbr,
        dist=dist,
        step1=step1,
        step2=step2,
        avoid=avoid,
        **settings,
        marks=mark_cells,
        first_line=first,
    )


def resolve(
    name_or_path: str | Path, directory: Path = LAYOUT_DIR, what: str = "layout"
) -> Path:
    """Map a layout name (directory/NAME.txt) or a file path to a path; LayoutError
    naming the layouts of `directory` if neither."""
    p = Path(name_or_path)
    if p.suffix == "" and not p.exists():
        p = directory / f"{name_or_path}.txt"
    if not p.is_file():
        known = ", ".join(sorted(x.stem for x in directory.glob("*.txt")))
        raise LayoutError(
            f"no such {what} file or name ({directory.name}: {known})",
            str(name_or_path),
        )
    return p


def read(path: Path) -> str:
    """The text of a layout file; LayoutError naming the file if it cannot be read."""
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise LayoutError(f"cannot read: {exc}", str(path)) from None


def load(name_or_path: str | Path) -> Layout:
    """Load a layout by paper name (e.g. 'divided_room') or by file path."""
    path = resolve(name_or_path)
    return _parse_once(read(path), str(path), path.stem)


@functools.lru_cache(maxsize=32)
def _parse_once(text: str, source: str, name: str) -> Layout:
    """parse, once per (text, source, name): a pipeline loads its layout a dozen times
    and the shortest-path tables take a quarter of a second. Keyed on the text, so an
    edited file is parsed again; the cached arrays are read-only."""
    lay = parse(text, source=source, name=name)
    for v in vars(lay).values():
        if isinstance(v, np.ndarray):
            v.flags.writeable = False
    return lay


def describe(lay: Layout) -> str:
    """Human-readable summary: grid, tiles found, what each agent can reach."""
    out = [
        f"layout {lay.name}: {lay.height}x{lay.width}, reset every {lay.reset_period} "
        f"steps, episodes of {lay.max_steps}, {lay.chop_steps} chops per lettuce",
        "",
    ]
    out += ["  " + row for row in lay.rows] + [""]
    counts = {t: int((lay.tiles == t).sum()) for t in Tile}
    out.append(
        "tiles: "
        + ", ".join(
            f"{CHAR_OF_TILE[t]} {t.name.lower()} x{n}" for t, n in counts.items() if n
        )
    )
    for agent, role in enumerate(("trustor A", "partner H")):
        got = sorted(
            {
                Tile(t).name.lower()
                for t, ok in zip(lay.station_tiles, lay.reach[agent], strict=True)
                if ok
            }
        )
        cells = int(lay.reach_cells[agent].sum())
        out.append(f"{role}: walks {cells} cells, reaches {', '.join(got)}")
    shared = sorted(
        {
            Tile(t).name.lower()
            for t, ok in zip(lay.station_tiles, lay.shared, strict=True)
            if ok
        }
    )
    out.append(f"both reach: {', '.join(shared) or 'nothing'}")
    n_slots = int((lay.slots >= 0).sum())
    out.append(
        f"item slots (counters + boards) in the observation: {n_slots}/{MAX_SLOTS}"
    )
    return "\n".join(out)


def main(argv=None) -> int:
    """Check layout files: print each one's summary, or its error with exit code 2."""
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(
            "usage: python -m jaxtrust.kitchen.layout PATH_OR_NAME [...]",
            file=sys.stderr,
        )
        return 2
    code = 0
    for arg in args:
        try:
            print(describe(load(arg)))
        except LayoutError as exc:
            print(f"error: {exc}", file=sys.stderr)
            code = 2
    return code


if __name__ == "__main__":
    sys.exit(main())
