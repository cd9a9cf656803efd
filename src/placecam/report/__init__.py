"""Figures and the HTML report of an experiment (the paper's Tables I-II and Figures 3-6)."""

from .html import build_report

__all__ = ["build_report"]
