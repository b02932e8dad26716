"""The demo report: an offline HTML page with interactive 3-D views, PNG figures, and a browser check."""

from affordgrasp.report.browser import BrowserCheck, CheckOptions, check_report, find_chromium
from affordgrasp.report.figures import FigureOptions, bar_png, object_figure, object_png
from affordgrasp.report.html import ReportOptions, write_report
from affordgrasp.report.model import Mesh, ReportObject, ReportRegion, ReportTable

__all__ = ["BrowserCheck", "CheckOptions", "FigureOptions", "Mesh", "ReportObject", "ReportOptions", "ReportRegion",
           "ReportTable", "bar_png", "check_report", "find_chromium", "object_figure", "object_png", "write_report"]
