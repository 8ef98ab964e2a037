"""The static HTML page: sortable tables and inline plots, loading nothing from the network."""

from __future__ import annotations

from collections.abc import Sequence
from html import escape

from ahtbench.leaderboard.charts import category_chart, crossplay_heatmap, curves_chart
from ahtbench.leaderboard.paper import Curve, PaperTable
from ahtbench.leaderboard.ranking import Leaderboard
from ahtbench.leaderboard.views import (
    CI_TEXT,
    ROLE_TEXT,
    View,
    paper_view,
    provenance_text,
    ranking_view,
)

# -- HTML --------------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5rem auto;max-width:1400px;padding:0 1rem;
color:#222}
h1{margin-bottom:.2rem}
.provenance,.note{color:#555;font-size:.85rem;max-width:70rem}
.scroll{overflow-x:auto}
table{border-collapse:collapse;font-size:.85rem;margin:.5rem 0}
th,td{padding:.25rem .5rem;border-bottom:1px solid #ddd;white-space:nowrap}
th{background:#f3f3f3;cursor:pointer;user-select:none;position:sticky;top:0}
th[aria-sort=ascending]::after{content:" \\25B2"}
th[aria-sort=descending]::after{content:" \\25BC"}
td.num,th.num{text-align:right}
tr.reference td{background:#f5f9ff}
tr.floor td{background:#f7f7f7;color:#555}
figure{margin:1rem 0}
"""

# Sorts a table by a column on a click on its header (numbers by value, text alphabetically,
# empty cells last); `#sort=<table id>:<column>:<asc|desc>` in the URL sorts on load.
_JS = """
(function () {
  function key(cell) {
    var v = cell.getAttribute('data-sort');
    if (v === null || v === '') return null;
    var n = Number(v);
    return isNaN(n) ? v.toLowerCase() : n;
  }
  function sortTable(table, col, dir) {
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = key(a.cells[col]), y = key(b.cells[col]);
      if (x === null || y === null) return (x === null) - (y === null);
      return (x < y ? -1 : x > y ? 1 : 0) * (dir === 'ascending' ? 1 : -1);
    });
    rows.forEach(function (r) { body.appendChild(r); });
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, i) {
      if (i === col) th.setAttribute('aria-sort', dir); else th.removeAttribute('aria-sort');
    });
  }
  var tables = document.querySelectorAll('table.sortable');
  Array.prototype.forEach.call(tables, function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, col) {
      th.addEventListener('click', function () {
        var now = th.getAttribute('aria-sort');
        sortTable(table, col, now === 'descending' ? 'ascending' : 'descending');
      });
    });
    table.setAttribute('data-sortable', 'ready');
  });
  var m = /^#sort=([\\w-]+):(\\d+):(asc|desc)$/.exec(location.hash);
  var target = m && document.getElementById(m[1]);
  if (target) sortTable(target, Number(m[2]), m[3] === 'asc' ? 'ascending' : 'descending');
})();
"""


def html_table(view: View) -> str:
    """A sortable HTML table (cells carry ``data-sort``), its notes below."""
    out = [f'<div class="scroll"><table id="{escape(view.id)}" class="sortable">', "<thead><tr>"]
    for header, numeric in zip(view.headers, view.numeric, strict=True):
        cls = ' class="num"' if numeric else ""
        out.append(f'<th scope="col"{cls}>{escape(header)}</th>')
    out.append("</tr></thead>")
    out.append("<tbody>")
    for row in view.rows:
        role = row[2].text if view.id == "ranking" and len(row) > 2 else ""
        out.append(f'<tr class="{role}">' if role in ROLE_TEXT.values() else "<tr>")
        for cell, numeric in zip(row, view.numeric, strict=True):
            sort = "" if cell.sort is None else str(cell.sort)
            cls = ' class="num"' if numeric else ""
            out.append(f'<td{cls} data-sort="{escape(sort)}">{escape(cell.text)}</td>')
        out.append("</tr>")
    out.append("</tbody></table></div>")
    out += [f'<p class="note">{escape(n)}</p>' for n in view.notes]
    return "\n".join(out)


def html_page(
    title: str, sections: Sequence[tuple[str, str, str]], footer: str, subtitle: str = ""
) -> str:
    """A self-contained page: no external resources, so it opens from disk.

    Args:
        sections: (id, heading, HTML body) in order.
        footer: the provenance line at the bottom.
    """
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{escape(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<header><h1>{escape(title)}</h1>",
        f'<p class="provenance">{escape(subtitle)}</p></header>' if subtitle else "</header>",
        "<main>",
    ]
    for sid, heading, body in sections:
        out += [f'<section id="{escape(sid)}">', f"<h2>{escape(heading)}</h2>", body, "</section>"]
    out += [
        "</main>",
        f'<footer><p class="provenance">{escape(footer)}</p></footer>',
        f"<script>{_JS}</script>",
        "</body>",
        "</html>",
        "",
    ]
    return "\n".join(out)


def _figure(svg: str, caption: str) -> str:
    return f'<figure>{svg}<figcaption class="note">{escape(caption)}</figcaption></figure>'


def leaderboard_html(lb: Leaderboard, paper: PaperTable, curves: dict[str, Sequence[Curve]]) -> str:
    """The leaderboard page: ranking, category chart, paper-style table, cross-play heatmaps and
    learning curves, all inline."""
    sections = [
        ("ranking-section", "Ranking", html_table(ranking_view(lb))),
        (
            "categories",
            "Normalized score by partner category",
            _figure(
                category_chart(lb, standalone=False),
                f"Bars: normalized score; whiskers: {CI_TEXT}. Hover a bar for its numbers.",
            ),
        ),
        ("paper-section", "Paper-style table", html_table(paper_view(paper))),
        (
            "crossplay",
            "Cross-play: entries × partners",
            "\n".join(
                _figure(
                    crossplay_heatmap(lb, lay, standalone=False),
                    "Numbers: mean return with the partner (both seats); colour: normalized "
                    "score; grey: no reference return or not evaluated.",
                )
                for lay in lb.layouts
            ),
        ),
        (
            "curves",
            "Learning curves of the reference entries",
            "\n".join(
                _figure(
                    curves_chart(lay, cs, standalone=False),
                    "Mean sparse return of the "
                    "training episodes finished in each PPO update (agents/reference).",
                )
                for lay, cs in curves.items()
            )
            or '<p class="note">No learning curves in agents/reference yet.</p>',
        ),
    ]
    subtitle = (
        "Agents ranked by their normalized score with held-out, human-like partners in "
        "Overcooked; click a column header to sort."
    )
    return html_page("ahtbench leaderboard", sections, provenance_text(lb.provenance), subtitle)
