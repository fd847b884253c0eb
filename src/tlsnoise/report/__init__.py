"""Figures and the self-contained HTML report, drawn from ``result.json`` alone."""

from .figures import make_figures
from .html import render_html, write_report

__all__ = ["make_figures", "render_html", "write_report"]
