"""Where the reports of benchmarks and studies go.

A command that measures something writes a Markdown report. By default it goes to
``outputs/benchmarks/<name>.md`` (untracked), so running a command never rewrites the tracked figures
under ``benchmarks/results/``; they change only when a command is asked to write there
(``--report benchmarks/results/<name>.md``).
"""

from __future__ import annotations

from pathlib import Path

REPORT_DIR = Path("outputs") / "benchmarks"


def default_report(name: str) -> Path:
    """``outputs/benchmarks/<name>.md`` (relative to the current directory)."""
    return REPORT_DIR / f"{name}.md"


def write_report(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` (parents created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
