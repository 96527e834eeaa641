"""The table of docs/STABILITY.md, its summary line, and the generated
block of that page.

The block is a function of its rows alone (`render_block(rows, device)`):
the summary line counts the rows by the status their result cell starts
with, so a page whose block is not what `render_block` makes of its own
rows was edited by hand (tests/test_reports.py checks the committed page).
`make stability` rewrites the block through slim_verify/docblock.py.
"""

from __future__ import annotations

import re

from .base import STATUSES, CaseResult, _fmt, _value

COLUMNS = ("case", "stage", "covered", "depth worst", "depth ok", "normal worst (deg)", "normal ok",
           "distance worst", "NaN", "other", "bound", "result")
BLOCK_NAME = "make stability (python -m slim_addon stability --write docs/STABILITY.md)"
GPU_PREFIX = "GPU: "


def result_status(r: CaseResult) -> str:
    """The result cell: the status (one of STATUSES), then why."""
    if r.status == "skipped":
        return f"skipped: {r.skipped}"
    if r.status == "open":
        return f"open: {r.case.open_finding} (misses: {'; '.join(r.failures)})"
    if r.status == "FAIL":
        return "FAIL: " + "; ".join(r.failures)
    return f"pass: {r.raised}" if r.raised else "pass"


def result_row(r: CaseResult) -> list[str]:
    m = r.measurement
    if m is None:
        return [r.case.name, r.case.stage, "-", "-", "-", "-", "-", "-", "-", "-", r.case.bound.text(),
                result_status(r)]
    names = [c.name for c in r.case.bound.checks] + list(r.case.bound.info)
    other = ", ".join(f"{n} {_fmt(_value(m, n))}" for n in dict.fromkeys(names)
                      if n not in ("depth_worst", "normal_worst", "distance_worst"))
    return [r.case.name, r.case.stage, str(m.covered), _fmt(m.depth_worst), _fmt(m.depth_ok), _fmt(m.normal_worst),
            _fmt(m.normal_ok), _fmt(m.distance_worst), str(m.nan_count), other or "-", r.case.bound.text(),
            result_status(r)]


def row_status(row: list[str]) -> str:
    """The status a table row's result cell starts with."""
    word = re.match(r"[A-Za-z]+", row[-1])
    status = word.group(0) if word else ""
    if status not in STATUSES:
        raise ValueError(f"row {row[0]!r}: result {row[-1][:40]!r} starts with none of {', '.join(STATUSES)}")
    return status


def _markdown_rows(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join(" --- " for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def format_table(results: list[CaseResult], markdown: bool = False) -> str:
    rows = [result_row(r) for r in results]
    if markdown:
        return _markdown_rows(rows)
    widths = [max(len(c), *(len(row[i]) for row in rows)) if rows else len(c) for i, c in enumerate(COLUMNS)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*COLUMNS), fmt.format(*("-" * w for w in widths))] + [fmt.format(*r) for r in rows])


def summary_from_statuses(statuses: list[str]) -> str:
    """'P of N cases passed, F failed[, O open][, S skipped]'."""
    count = {s: statuses.count(s) for s in STATUSES}
    text = f"{count['pass']} of {len(statuses)} cases passed, {count['FAIL']} failed"
    if count["open"]:
        text += f", {count['open']} open"
    if count["skipped"]:
        text += f", {count['skipped']} skipped"
    return text


def summary_line(results: list[CaseResult]) -> str:
    return summary_from_statuses([r.status for r in results])


def render_block(rows: list[list[str]], device: str = "") -> str:
    """The generated part of docs/STABILITY.md: the table, the GPU it ran
    on, and the summary counted from the rows."""
    parts = [_markdown_rows(rows)]
    if device:
        parts.append(GPU_PREFIX + device)
    parts.append(summary_from_statuses([row_status(row) for row in rows]))
    return "\n\n".join(parts)


def markdown_block(results: list[CaseResult], device: str = "") -> str:
    return render_block([result_row(r) for r in results], device)


def parse_block(text: str) -> tuple[list[list[str]], str, str]:
    """(table rows, GPU device, summary line) of a generated block."""
    rows, device, summary = [], "", ""
    for line in text.strip().splitlines():
        if line.startswith("| ") and not line.startswith("| " + COLUMNS[0] + " |") and "| --- |" not in line:
            cells = re.split(r"(?<!\\)\|", line.strip())[1:-1]
            rows.append([c.strip().replace("\\|", "|") for c in cells])
        elif line.startswith(GPU_PREFIX):
            device = line[len(GPU_PREFIX):]
        elif re.match(r"\d+ of \d+ cases passed", line):
            summary = line
    return rows, device, summary


def write_page_block(page, results: list[CaseResult], device: str = "") -> None:
    """Rewrite the generated block of `page` (atomically, docblock.py)."""
    from ..docblock import replace_block

    replace_block(page, BLOCK_NAME, markdown_block(results, device))
