"""Layout parsing, validation errors and the shortest-path tables."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxtrust.kitchen import layout, tables
from jaxtrust.kitchen.constants import Tile
from jaxtrust.kitchen.layout import LayoutError, parse

GOOD = """\
#######
#A.L.P#
#..#..#
#K.H.D#
#######
"""


def test_paper_layouts_load_and_reach_everything_they_need():
    for name in layout.PAPER_LAYOUTS:
        lay = layout.load(name)
        assert lay.name == name
        for tile in layout.REQUIRED:
            assert lay.reach[:, lay.station_tiles == tile].any(), (name, tile)
        assert (lay.station_tiles == Tile.BAD_LETTUCE).any(), name


def test_resource_asymmetry_settings_and_divided_room_split():
    ra = layout.load("resource_asymmetry")
    assert ra.reset_period == 70 and ra.max_steps == 400
    dr = layout.load("divided_room")
    assert dr.reset_period == 100
    # the trustor cannot walk into the partner's side, only the counter is shared
    assert not (dr.reach_cells[0] & dr.reach_cells[1]).any()
    assert set(dr.station_tiles[dr.shared]) == {Tile.COUNTER}
    # and the bad lettuce lies on the partner's side only
    bad = dr.station_tiles == Tile.BAD_LETTUCE
    assert dr.reach[1, bad].all() and not dr.reach[0, bad].any()


def test_grid_only_text_loads_with_default_settings():
    lay = parse(GOOD)
    assert (lay.height, lay.width) == (5, 7)
    assert (lay.reset_period, lay.max_steps, lay.chop_steps) == (100, 400, 3)
    assert lay.starts.tolist() == [1 * 7 + 1, 3 * 7 + 3]


def test_settings_after_blank_line():
    lay = parse(GOOD + "\nreset_period = 70\nmax_steps: 200 ; a comment\n")
    assert (lay.reset_period, lay.max_steps) == (70, 200)


def _err(text):
    with pytest.raises(LayoutError) as exc:
        parse(text, source="bad.txt")
    return exc.value


@pytest.mark.parametrize(
    "text, line, col, words",
    [
        (GOOD.replace("L", "Q"), 2, 4, "unknown character 'Q'"),
        (GOOD.replace("#..#..#", "#..#.."), 3, 7, "ragged row"),
        (GOOD.replace("#A.L.P#", ".A.L.P#"), 2, 1, "no border"),
        (GOOD.replace("#K.H.D#", "#K.A.D#"), 4, 4, "duplicated start 'A'"),
        (GOOD.replace(".P#", "HP#"), 4, 4, "duplicated start 'H'"),  # the later one
        (GOOD + "\nspeed = 3\n", 7, 1, "unknown setting 'speed'"),
        (GOOD + "\nmax_steps = lots\n", 7, 13, "needs an integer"),
    ],
)
def test_bad_layouts_name_line_and_column(text, line, col, words):
    e = _err(text)
    assert words in str(e)
    assert (e.source, e.line, e.col) == ("bad.txt", line, col)
    assert str(e).startswith(f"bad.txt:{line}:{col}: ")


def test_missing_start_and_missing_tile():
    assert "missing start 'H'" in str(_err(GOOD.replace("H", ".")))
    assert "required tile 'D' (delivery) is missing" in str(
        _err(GOOD.replace("D", "#"))
    )


def test_unreachable_required_tile_points_at_it():
    # the plates at line 2, column 6 have walls on every side
    text = "#######\n#A.L#P#\n#..#.##\n#K.H.D#\n#######\n"
    e = _err(text)
    assert "'P' (plates) cannot be reached" in str(e)
    assert (e.line, e.col) == (2, 6)


def test_too_large_and_too_many_slots():
    big = "\n".join(["#" * 40] * 30)
    assert "outside the tables' bounds" in str(_err(big))
    row = "#" + "-" * 9 + "#"
    text = "\n".join(["###########", row, "#A.......H#", "#L.P.K.D..#", "###########"])
    e = _err(text)
    assert "observation has 8 slots" in str(e) and e.line == 2


def test_empty_text_and_missing_file():
    assert "no grid rows" in str(_err("\n\n"))
    with pytest.raises(LayoutError, match="no such layout"):
        layout.load("no_such_layout")


def test_cli_prints_summary_or_error(tmp_path, capsys):
    assert layout.main(["divided_room"]) == 0
    out = capsys.readouterr().out
    assert "both reach: counter" in out and "#A...#...H..L" in out
    bad = tmp_path / "bad.txt"
    bad.write_text(GOOD.replace("L", "?"))
    assert layout.main([str(bad)]) == 2
    assert f"{bad}:2:4: unknown character '?'" in capsys.readouterr().err


@st.composite
def grids(draw):
    h = draw(st.integers(3, 7))
    w = draw(st.integers(3, 7))
    cells = draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))
    return np.array(cells, bool).reshape(h, w)


def _brute_force(walk):
    """Floyd-Warshall over the 4-neighbour graph of walkable cells."""
    h, w = walk.shape
    n = h * w
    d = np.full((n, n), tables.INF, np.int64)
    for a in range(n):
        if walk.flat[a]:
            d[a, a] = 0
            r, c = divmod(a, w)
            for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= rr < h and 0 <= cc < w and walk[rr, cc]:
                    d[a, rr * w + cc] = 1
    for k in range(n):
        d = np.minimum(d, d[:, k : k + 1] + d[k : k + 1, :])
    return np.minimum(d, tables.INF)


@settings(max_examples=40, deadline=None)
@given(grids())
def test_bfs_tables_equal_brute_force(walk):
    assert np.array_equal(tables.all_pairs(walk), _brute_force(walk))


@settings(max_examples=25, deadline=None)
@given(grids(), st.integers(0, 48))
def test_station_tables_follow_shortest_paths(walk, pick):
    n = walk.size
    station = pick % n
    walk = walk.copy()
    walk.flat[station] = False
    nbr = tables.neighbours(walk)
    dist, s1, s2 = tables.station_tables(walk, np.array([station]), nbr)
    pairs = _brute_force(walk)
    adj = tables.adjacent_walkable(walk, station)
    for c in np.flatnonzero(walk.reshape(-1)):
        want = min([pairs[c, a] for a in adj], default=tables.INF)
        assert dist[c, 0] == want
        if 0 < want < tables.INF:
            assert pairs[c, s1[c, 0]] == 1 and dist[s1[c, 0], 0] == want - 1
            others = [m for m in range(n) if pairs[c, m] == 1 and m != s1[c, 0]]
            if others:  # step2: the best other neighbour, a shortest step if one exists
                assert s2[c, 0] in others
                assert dist[s2[c, 0], 0] == min(dist[m, 0] for m in others)
            else:
                assert s2[c, 0] == c


def test_a_file_is_parsed_again_after_an_edit_and_its_arrays_are_read_only(tmp_path):
    path = tmp_path / "kitchen.txt"
    text = (layout.resolve("resource_asymmetry")).read_text()
    path.write_text(text)
    first = layout.load(str(path))
    assert first.max_steps == 400
    assert layout.load(str(path)) is first  # parsed once for the same text
    path.write_text(text.replace("max_steps = 400", "max_steps = 200"))
    assert layout.load(str(path)).max_steps == 200
    with pytest.raises(ValueError):  # a cached layout cannot be changed by its users
        first.dist[0, 0] = 7
