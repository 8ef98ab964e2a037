"""Text rendering of one game of a batched state, plain or coloured with rich.

Every cell is three characters wide. Tiles: ``X`` counter, ``O`` onion pile, ``D`` plate pile,
``S`` serving spot; a counter carrying an item shows it in lower case (``o`` onion, ``d`` plate,
``s`` soup). Pots: ``P`` and the number of onions (``P0``..``P3``), ``~`` and the cooking time left
while cooking, ``P!`` when ready. Players: their number (1 or 2), an arrow for their facing and
what they hold (``o``, ``d``, ``s``).
"""

from __future__ import annotations

from rich.text import Text

from ahtbench.overcooked.engine import POT_EMPTY, POT_FULL, POT_READY, CellCode, State

_ARROWS = "^v><"
_HELD = " ods"
_STATIC = {
    CellCode.FLOOR: "   ",
    CellCode.COUNTER: " X ",
    CellCode.COUNTER_ONION: " o ",
    CellCode.COUNTER_PLATE: " d ",
    CellCode.COUNTER_SOUP: " s ",
    CellCode.ONION_PILE: " O ",
    CellCode.PLATE_PILE: " D ",
    CellCode.SERVING: " S ",
}
_STYLE = {
    "o": "yellow",
    "O": "bold yellow",
    "d": "white",
    "D": "bold white",
    "s": "green",
    "S": "bold green",
    "X": "bright_black",
    "P": "red",
    "~": "bold red",
    "1": "bold cyan",
    "2": "bold magenta",
}


def _cell_text(code: int) -> str:
    if code < CellCode.POT:
        return _STATIC[CellCode(code)]
    status = code - CellCode.POT
    if status == POT_READY:
        return "P! "
    if status < POT_FULL:
        return f"~{status:<2d}"
    return f"P{POT_EMPTY - status} "


def render_text(state: State, game: int = 0) -> str:
    """Plain-text picture of one game, one line per grid row."""
    layout = state.layout
    cells = [_cell_text(int(c)) for c in state.cells[game]]
    for player in (0, 1):
        cells[int(state.pos[game, player])] = (
            f"{player + 1}{_ARROWS[state.facing[game, player]]}{_HELD[state.held[game, player]]}"
        )
    w = layout.width
    return "\n".join("".join(cells[r * w : (r + 1) * w]) for r in range(layout.height))


def render_rich(state: State, game: int = 0, score: float | None = None) -> Text:
    """The same picture with colours, and a status line (step and score)."""
    text = Text()
    for line in render_text(state, game).split("\n"):
        for ch in line:
            text.append(ch, style=_STYLE.get(ch, ""))
        text.append("\n")
    status = f"step {int(state.time[game])}"
    if score is not None:
        status += f"   score {score:g}"
    text.append(status, style="dim")
    return text
