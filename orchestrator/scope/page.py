"""Where the page's files are, and a check that they are all there before anything starts."""
from __future__ import annotations

import importlib.util
from pathlib import Path

from orchestrator.cosim.errors import UsageError

__all__ = ["WEB", "uplot_dir", "check_page"]

WEB = Path(__file__).resolve().parent / "web"


def uplot_dir() -> Path:
    """Where ``make setup`` installs uPlot (``npm ci`` in the web folder, pinned by its package-lock.json)."""
    return WEB / "node_modules" / "uplot" / "dist"


def check_page() -> None:
    """The server library and the plotting library are installed (one line, exit 2, if not)."""
    if importlib.util.find_spec("tornado") is None:
        raise UsageError("the scope needs tornado: pip install 'tornado>=6.4' (make setup installs it)")
    missing = [n for n in ("uPlot.iife.min.js", "uPlot.min.css") if not (uplot_dir() / n).is_file()]
    if missing:
        raise UsageError(f"the scope's page needs uPlot ({missing[0]} is missing): run make setup, or "
                         f"npm ci --prefix {WEB}")
