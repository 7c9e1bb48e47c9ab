"""``report.html``: one self-contained page (images inline as base64, videos linked) with a
load-time check that counts broken images (the slow browser test reads it)."""

from __future__ import annotations

import base64
import html
from pathlib import Path as FilePath

from experiments.configuration.config import Config, dumps

CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:24px auto;max-width:1400px;padding:0 16px;color:#222}
table{border-collapse:collapse;margin:8px 0 20px;font-size:12.5px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left}th{background:#f2f2f2}
img{max-width:100%;border:1px solid #ddd;margin:4px 0}pre{background:#f7f7f7;padding:8px;overflow:auto;font-size:12px}
.fig{display:inline-block;vertical-align:top;width:48%;margin-right:1%}li{margin:2px 0}
#findings{font-size:13px;margin:4px 0}#findings li{margin:2px 0}.map img{max-height:330px;width:auto}
h1{margin:0 0 4px;font-size:24px}
"""


CHECK = """
window.addEventListener('load', function () {
  var imgs = Array.from(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); }).length;
  document.documentElement.setAttribute('data-images', String(imgs.length));
  document.documentElement.setAttribute('data-broken-images', String(broken));
  var findings = document.getElementById('findings'), map = document.querySelector('.map img');
  var bottom = Math.max(findings ? findings.getBoundingClientRect().bottom : 0,
                        map ? map.getBoundingClientRect().bottom : 0);
  document.documentElement.setAttribute('data-first-screen', String(Math.ceil(bottom)));
  document.documentElement.setAttribute('data-viewport', String(window.innerHeight));
});
"""


def _html_table(head: list[str], body: list[list[str]]) -> str:
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>" for cells in body)
    return "<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>" + rows + "</table>"


def _list(items) -> str:
    return html.escape(", ".join(items))


def _img(file: FilePath) -> str:
    data = base64.b64encode(file.read_bytes()).decode()
    name = html.escape(file.stem)
    return f'<div class="fig"><img alt="{name}" src="data:image/png;base64,{data}"><br>{name}</div>'


def _map_figure(figures: list[FilePath]) -> str:
    """The map's figure (``map.png``), for the first screen; "" when the study drew none."""
    for f in figures:
        if f.name == "map.png":
            data = base64.b64encode(f.read_bytes()).decode()
            return f'<div class="map"><img alt="map" src="data:image/png;base64,{data}"></div>'
    return ""


def _about(cfg: Config) -> str:
    """What the study ran and how its numbers are made."""
    return (
        f"<p>Plants: {_list(cfg.study.keys)}; paths: {_list(cfg.study.paths)}; "
        f"controllers: {_list(cfg.study.controllers)}; residuals: {_list(cfg.study.residuals) or 'none'}; "
        f"{len(cfg.study.seeds)} unseen-condition seeds, {len(cfg.study.paper_seeds)} at the paper's realisation "
        f"(Table II), {len(cfg.study.other_seeds)} for the other cells at the paper's phase; "
        f"{len(cfg.study.training_seeds)} training seed{'s' if len(cfg.study.training_seeds) > 1 else ''} "
        "per learned cell. Mean ± std over the runs not lost (a lost run — it failed, or its position RMSE "
        "exceeds the path's band — is counted apart); for a learned controller of several training seeds, "
        "over the training seeds. A ratio is paired (a run and the baseline's at its condition, over "
        "conditions × training seeds) with its 95% bootstrap interval; a finding says better or worse only "
        "where that interval excludes 1. Every number on this page is computed from the study directory.</p>"
    )


def _cost(seconds: dict[str, tuple] | None) -> list[str]:
    """The cost section (``seconds``: the units' seconds by kind, and each training's)."""
    if not seconds:
        return []
    return [
        "<h2>What the study cost (seconds)</h2>",
        "<p>Wall time of each unit where it ran (<code>timings.jsonl</code>), by kind, and each "
        "training's own clock (<code>training.json</code>): timings, so in no file of "
        "<code>tables/</code>.</p>",
        _html_table(*seconds["units"]),
        _html_table(*seconds["trainings"]),
    ]


SECTIONS = {
    "floor": (
        "The floor: MPPI's own error, with nothing to mismatch",
        "At each condition, nominal MPPI on a plant its model describes exactly (the kinematic bicycle "
        "at its defaults, δ(t) off: the <em>exact model</em>), paired with each baseline by condition: the "
        "share of the baseline's error that MPPI makes itself and no prediction model removes (the car "
        "adds what no model removes besides, so it is an optimistic bound). Beside it, every learned "
        "controller against the same baseline. <code>mjx-vehicle floor</code> asks it of other settings "
        "and seeds.",
    ),
    "decomposition": (
        "What a state-only model could learn (the mismatch decomposition)",
        "Of the bicycle's H-step position MSE on held-out laps: what knowing δ(t) removes (clock "
        "share) and what a gradient-boosting regressor on the state and the control removes (state "
        "share: the ceiling of a learned state-only residual), ± the standard deviation over its replicas "
        "(draws of test worlds) and, where it was drawn at several seeds, over those (draws of fit laps, "
        "regressor and worlds). The transfer table shows it beside every learned row.",
    ),
}
"""The tables a study has only sometimes: name → (heading, what it is)."""


def _section(tables: dict, name: str) -> list[str]:
    """The section of the table ``name`` (:data:`SECTIONS`), where the study has it."""
    if name not in tables:
        return []
    title, text = SECTIONS[name]
    return [f"<h2>{title}</h2>", f"<p>{text}</p>", _html_table(*tables[name])]


def report_html(
    cfg: Config,
    tables: dict[str, tuple],
    findings: list[str],
    figures: list[FilePath],
    videos: dict[str, tuple],
    headline: list[str] = (),
    seconds: dict[str, tuple] | None = None,
) -> str:
    """The page: first the generated findings (``headline``) and the map's figure, then Table II,
    then everything else (``seconds``: the cost tables, timings that no table file holds)."""
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>mjx-vehicle study</title>",
        f"<style>{CSS}</style><script>{CHECK}</script></head><body>",
        "<h1>mjx-vehicle study</h1>",
        "<h2>Findings</h2><ul id='findings'>" + "".join(f"<li>{html.escape(f)}</li>" for f in headline) + "</ul>",
        _map_figure(figures),
        "<h2>Table II (the paper's layout)</h2>",
        _html_table(*tables["table2"]),
        "<h2>This study</h2>",
        _about(cfg),
        "<h2>Where ICODE-MPPI loses</h2><ul>" + "".join(f"<li>{html.escape(f)}</li>" for f in findings) + "</ul>",
        _html_table(*tables["losses"]),
        "<h2>The map: who wins where</h2>",
        "<p>Per plant (and scenario) and path, over the unseen conditions: every learned controller and every "
        "observer — no best-of on these runs — with its lost runs and its paired ratio (95% bootstrap "
        "interval) against nominal MPPI and against each observer, beside the oracle (it knows δ(t)) and the "
        "physics planner (the plant's own physics; called a ceiling only where it is the best of its cell) "
        "and the decomposition's state / clock shares. The figure "
        "<code>map.png</code> draws each learned ÷ observer ratio with its interval, one row per cell, "
        "its state share in the label.</p>",
        _html_table(*tables["map"]),
        "<h2>Transfer: every learned controller, against nominal MPPI and the observer</h2>",
        _html_table(*tables["transfer"]),
        *_section(tables, "floor"),
        *_section(tables, "decomposition"),
        "<h2>All controllers</h2>",
        _html_table(*tables["full"]),
        "<h2>Training</h2>",
        _html_table(*tables["training"]),
        *_cost(seconds),
        "<h2>Figures</h2>",
        "".join(_img(f) for f in figures),
        "<h2>Videos</h2><ul>",
    ]
    for name, (file, labels) in videos.items():
        parts.append(f"<li><a href='{html.escape(file)}'>{html.escape(name)}</a> (left to right: {_list(labels)})</li>")
    parts += ["</ul>", "<h2>Config</h2>", f"<pre>{html.escape(dumps(cfg))}</pre>", "</body></html>"]
    return "\n".join(parts)
