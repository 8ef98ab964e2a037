"""Rendering the leaderboard's data as terminal tables, Markdown, CSV, LaTeX, SVG plots and a
static HTML page; every function is pure (data in, text out) except `write_outputs`.

The code lives in `ahtbench.leaderboard`: `views` (display tables every format renders),
`tables` (terminal, Markdown, LaTeX, CSV), `charts` (SVG), `page` (HTML), `documents` (whole
documents and files); this module keeps their names in one place.
"""

from ahtbench.leaderboard.charts import (
    category_chart,
    crossplay_heatmap,
    curves_chart,
    plot_files,
)
from ahtbench.leaderboard.documents import (
    leaderboard_files,
    leaderboard_latex,
    leaderboard_markdown,
    single_view_files,
    write_outputs,
)
from ahtbench.leaderboard.page import (
    html_page,
    html_table,
    leaderboard_html,
)
from ahtbench.leaderboard.tables import (
    COMPARISON_CSV_HEADER,
    CROSSPLAY_CSV_HEADER,
    PAPER_CSV_HEADER,
    RANKING_CSV_HEADER,
    comparison_csv,
    crossplay_csv,
    escape_rich,
    latex_escape,
    latex_table,
    markdown_table,
    paper_csv,
    ranking_csv,
    rich_table,
)
from ahtbench.leaderboard.views import (
    CI_METHOD_TEXT,
    CI_TEXT,
    FLOOR_NAME,
    FORMATS,
    ROLE_TEXT,
    Cell,
    View,
    below_floor_text,
    comparison_view,
    paper_view,
    provenance_text,
    ranking_view,
    uninformative_text,
)

__all__ = [
    "CI_METHOD_TEXT",
    "CI_TEXT",
    "COMPARISON_CSV_HEADER",
    "CROSSPLAY_CSV_HEADER",
    "Cell",
    "FLOOR_NAME",
    "FORMATS",
    "PAPER_CSV_HEADER",
    "RANKING_CSV_HEADER",
    "ROLE_TEXT",
    "View",
    "below_floor_text",
    "category_chart",
    "comparison_csv",
    "comparison_view",
    "crossplay_csv",
    "crossplay_heatmap",
    "curves_chart",
    "escape_rich",
    "html_page",
    "html_table",
    "latex_escape",
    "latex_table",
    "leaderboard_files",
    "leaderboard_html",
    "leaderboard_latex",
    "leaderboard_markdown",
    "markdown_table",
    "paper_csv",
    "paper_view",
    "plot_files",
    "provenance_text",
    "ranking_csv",
    "ranking_view",
    "rich_table",
    "single_view_files",
    "uninformative_text",
    "write_outputs",
]
