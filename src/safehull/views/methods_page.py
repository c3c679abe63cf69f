"""The safety methods side by side: a sweep's rows over ``safety.method`` as a table (the
README's "Which filter, when"), a figure and a page (``safehull compare-methods``).

Every number comes from the sweep's rows (``metrics.parquet``): the page can be made again
from the table alone.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

METHOD_KEY = "set:safety.method"


def methods_grid(rows, order=None) -> tuple[list[str], list[str], dict]:
    """(scenarios, methods, {(scenario, method): row}): in ``order`` = (scenarios,
    methods) where given, then in the rows' order of first appearance."""
    scenarios, methods = (list(order[0]), list(order[1])) if order else ([], [])
    cells = {}
    for row in rows:
        scenario, method = row["scenario"], row.get(METHOD_KEY)
        if scenario not in scenarios:
            scenarios.append(scenario)
        if method not in methods:
            methods.append(method)
        cells[scenario, method] = row
    return scenarios, methods, cells


def _static_margin(row):
    values = [row.get(k) for k in ("min_obstacle_margin_m", "min_wall_margin_m")]
    values = [v for v in values if v is not None]
    return min(values) if values else None


def metres(value: float) -> str:
    """A margin in m with its sign: three decimals, two significant digits below 1 cm (a
    sub-millimetre loss must not read as -0.000)."""
    return f"{value:+.3f}" if abs(value) >= 0.01 or value == 0.0 else f"{value:+.2g}"


def safety_cell(row) -> str:
    """``+0.405 / 0 / 0, ok``: the smallest pair margin (m, bold when lost), collision
    steps, deadlocks left, the status; a wall or obstacle margin when it was lost."""
    if row is None:
        return "–"
    if row["status"] in ("invalid", "error"):
        return f"{row['status']}: {row.get('error') or ''}"[:120]
    margin = row.get("min_safety_margin_m")
    text = "–" if margin is None else metres(margin)
    if margin is not None and margin < 0.0:
        text = f"**{text}**"
    text += f" / {row.get('collision_steps', 0)} / {row.get('deadlocks_left', 0)}"
    static = _static_margin(row)
    if static is not None and static < 0.0:
        text += f" (a wall or obstacle {metres(static)})"
    return f"{text}, {row['status']}"


def time_cell(row) -> str:
    value = None if row is None else row.get("time_per_follower_period_us")
    return "–" if value is None else f"{value:.2f}"


def containment_cell(row) -> str:
    """The containment error's RMS over the last 10 % of the run, of the worst follower,
    and its final value (m)."""
    if row is None or row.get("containment_error_rms_tail_max_m") is None:
        return "–"
    final = row.get("containment_error_final_max_m")
    text = f"{row['containment_error_rms_tail_max_m']:.3g}"
    return text + (f" / {final:.3g}" if final is not None else "")


def methods_markdown(rows, order=None) -> str:
    """The three tables: safety (min pair margin m / collision steps / deadlocks left,
    status), containment (tail RMS / final, the worst follower's, m) and the engine time per
    follower and control period (µs, a mean); rows and columns in ``order`` (see
    :func:`methods_grid`)."""
    scenarios, methods, cells = methods_grid(rows, order)
    head = "| scenario | " + " | ".join(f"`{m}`" for m in methods) + " |\n"
    rule = "|---" * (len(methods) + 1) + "|\n"
    out = ["Min pair margin (m) / collision steps / deadlocks left, and the status\n\n",
           head, rule]  # fmt: skip
    for s in scenarios:
        out.append(f"| `{s}` | " + " | ".join(safety_cell(cells.get((s, m))) for m in methods)
                   + " |\n")  # fmt: skip
    out += ["\nContainment error of the worst follower, RMS over the last 10 % / final (m)\n\n",
            head, rule]  # fmt: skip
    for s in scenarios:
        out.append(f"| `{s}` | " + " | ".join(containment_cell(cells.get((s, m)))
                                              for m in methods) + " |\n")  # fmt: skip
    out += ["\nEngine time per follower and control period (µs, a mean over the run)\n\n",
            head, rule]  # fmt: skip
    for s in scenarios:
        out.append(f"| `{s}` | " + " | ".join(time_cell(cells.get((s, m))) for m in methods)
                   + " |\n")  # fmt: skip
    return "".join(out)


def methods_figure(rows, path: Path, order=None) -> None:
    """Grouped bars: each scenario's smallest pair margin by method (symmetric log scale,
    below the red line a margin lost)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from safehull.atomic import atomic_path

    scenarios, methods, cells = methods_grid(rows, order)
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(scenarios)), 3.8), layout="constrained")
    for k, method in enumerate(methods):
        values = [cells.get((s, method), {}).get("min_safety_margin_m") for s in scenarios]
        heights = [np.nan if v is None else v for v in values]
        ax.bar(np.arange(len(scenarios)) + (k - (len(methods) - 1) / 2) * width, heights,
               width, label=str(method))  # fmt: skip
    ax.axhline(0.0, color="tab:red", lw=1)
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_xticks(np.arange(len(scenarios)), scenarios, rotation=20, ha="right")
    ax.set_ylabel("smallest pair margin (m)")
    ax.legend(ncols=min(6, len(methods)), fontsize="small", loc="lower left")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def write_methods_page(rows, out: Path, spec_text: str, order=None) -> list[Path]:
    """``methods.md`` (the tables), ``methods_margin.png`` and ``methods.html`` (both,
    self-contained, with the spec that made them) into ``out``, in ``order`` (scenarios,
    methods); returns the paths."""
    from safehull.atomic import write_text_atomic

    out = Path(out)
    table = methods_markdown(rows, order)
    md, png, page = out / "methods.md", out / "methods_margin.png", out / "methods.html"
    write_text_atomic(md, table)
    methods_figure(rows, png, order)
    image = base64.b64encode(png.read_bytes()).decode()
    body = [_html_table(block) for block in table.split("\n\n") if block.startswith("|")]
    captions = [line for line in table.split("\n") if line and not line.startswith("|")]
    parts = ["<!doctype html><meta charset='utf-8'><title>safehull: which filter, when</title>",
             "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto}"
             "td,th{border:1px solid #ccc;padding:4px 8px}table{border-collapse:collapse}"
             "</style><h1>Which filter, when</h1>"]  # fmt: skip
    for caption, block in zip(captions, body, strict=False):
        parts.append(f"<h2>{html.escape(caption)}</h2>{block}")
    parts.append(f"<h2>Smallest pair margin</h2><img alt='margins' src='data:image/png;base64,"
                 f"{image}'><h2>The spec</h2><pre>{html.escape(spec_text)}</pre>")  # fmt: skip
    write_text_atomic(page, "".join(parts))
    return [md, png, page]


def _html_table(block: str) -> str:
    lines = [line for line in block.strip().split("\n") if not line.startswith("|---")]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    head = "".join(_html_cell("th", c) for c in rows[0])
    body = "".join("<tr>" + "".join(_html_cell("td", c) for c in r) + "</tr>" for r in rows[1:])
    return f"<table><tr>{head}</tr>{body}</table>"


def _html_cell(tag: str, text: str) -> str:
    lost = text.startswith("**")
    text = html.escape(text.replace("**", "").replace("`", ""))
    style = " style='color:#b00;font-weight:bold'" if lost else ""
    return f"<{tag}{style}>{text}</{tag}>"
