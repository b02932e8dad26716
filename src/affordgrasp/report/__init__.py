"""The demo report: an offline HTML page with interactive 3-D views, PNG figures, and a browser check."""

from affordgrasp.report.browser import BrowserCheck, CheckOptions, check_report, find_chromium
from affordgrasp.report.figures import FigureOptions, object_figure, object_png, write_png
from affordgrasp.report.html import ReportOptions, write_report
from affordgrasp.report.model import Mesh, ReportObject, ReportRegion, ReportTable, annotated_value

__all__ = ["BrowserCheck", "CheckOptions", "FigureOptions", "Mesh", "ReportObject", "ReportOptions", "ReportRegion",
           "ReportTable", "annotated_value", "check_report", "find_chromium", "object_figure", "object_png",
           "write_png", "write_report"]
