import pytest

from ahtbench.overcooked.layouts import (
    ALIASES,
    LAYOUTS,
    LayoutError,
    Tile,
    get_layout,
    load_layout_file,
    parse_grid,
)

GOOD = """
XXPXX
O1 2O
X   X
XDXSX
"""


@pytest.mark.parametrize("name", LAYOUTS)
def test_classic_layout_has_two_distinct_floor_starts(name):
    layout = LAYOUTS[name]
    a, b = layout.starts
    assert a != b
    assert layout.tiles[a] == Tile.FLOOR and layout.tiles[b] == Tile.FLOOR


@pytest.mark.parametrize("alias,name", ALIASES.items())
def test_alias_resolves_to_classic_layout(alias, name):
    assert get_layout(alias) is LAYOUTS[name]


def test_unknown_layout_name_lists_available_layouts():
    with pytest.raises(LayoutError, match="available: cramped_room, asymmetric_advantages"):
        get_layout("no_such_kitchen")


def test_unknown_layout_name_suggests_closest():
    with pytest.raises(LayoutError, match="did you mean 'cramped_room'"):
        get_layout("cramped_rom")


def test_parse_grid_ignores_indentation_and_blank_edges():
    assert (
        parse_grid("\n    XXPXX\n    O1 2O\n    X   X\n    XDXSX\n\n").rows == parse_grid(GOOD).rows
    )


@pytest.mark.parametrize(
    "grid,message",
    [
        ("XXPXX\nO1 2O\nX  X\nXDXSX", r"row 2 has 4 cells but row 0 has 5"),
        ("XXPXX\nO1 2O\nX Z X\nXDXSX", r"unknown symbol 'Z' at row 2, column 2"),
        ("WXPXX\nO1 2O\nX   X\nXDXSX", r"'W' at row 0, column 0 \(JaxMARL's wall"),
        ("XXXXX\nO1 2O\nX   X\nXDXSX", r"no pot 'P'"),
        ("XXPXX\nO1 2O\nX   X\nXDXXX", r"no serving spot 'S'"),
        ("XXPXX\nX1 2X\nX   X\nXDXSX", r"no onion pile 'O'"),
        ("XXPXX\nO1 2O\nX   X\nXXXSX", r"no dish pile 'D'"),
        ("XXPXX\nO1  O\nX   X\nXDXSX", r"no start cell '2' for player 1"),
        (
            "XXPXX\nO1 2O\nX 1 X\nXDXSX",
            r"start cell '1' appears more than once \(row 1, column 1, row 2, column 2\)",
        ),
        ("XXPXX\nO1 2O\n    X\nXDXSX", r"floor ' ' at row 2, column 0 lies on the grid's edge"),
        ("XXPXX\nO1  D\nX   X\nX2XSX", r"floor '2' at row 3, column 1"),
        ("", r"is empty"),
        ("XXPXX\n\nO1 2O\nXDXSX", r"row 1 is blank"),
    ],
)
def test_malformed_grid_raises_one_clear_error(grid, message):
    with pytest.raises(LayoutError, match=message):
        parse_grid(grid, "bad")


def test_layout_file_with_plain_grid_loads(tmp_path):
    path = tmp_path / "mine.txt"
    path.write_text(GOOD)
    layout = get_layout(str(path))
    assert layout.name == "mine" and layout.rows == parse_grid(GOOD).rows


def test_overcooked_ai_layout_dict_file_loads(tmp_path):
    path = tmp_path / "kitchen.layout"
    path.write_text(
        '{\n    "grid": """XXPXX\n        O1 2O\n        X   X\n        XDXSX""",\n'
        '    "start_bonus_orders": [],\n}\n'
    )
    assert load_layout_file(path).rows == parse_grid(GOOD).rows


def test_unreadable_layout_file_says_which(tmp_path):
    with pytest.raises(LayoutError, match="cannot read layout file"):
        load_layout_file(tmp_path / "missing.txt")


def test_a_binary_layout_file_is_refused_in_one_line(tmp_path):
    path = tmp_path / "photo.txt"
    path.write_bytes(bytes(range(128, 256)))
    with pytest.raises(LayoutError, match="is not text: write one grid row per line"):
        get_layout(str(path))


@pytest.mark.parametrize("name", ["gone.txt", "gone.layout", "kitchens/gone"])
def test_a_missing_layout_file_is_named_as_a_file(name):
    with pytest.raises(LayoutError, match=f"layout file '{name}' does not exist"):
        get_layout(name)


def test_layouts_are_hashable_and_equal_by_content():
    assert parse_grid(GOOD, "a") == parse_grid(GOOD, "a")
    assert len({parse_grid(GOOD, "a"), parse_grid(GOOD, "a")}) == 1
