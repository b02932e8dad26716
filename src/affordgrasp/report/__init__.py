"""The demo report: an offline HTML page with interactive 3-D views and PNG figures."""

from affordgrasp.report.figures import FigureOptions, object_figure, object_png, write_png
from affordgrasp.report.html import ReportOptions, write_report
from affordgrasp.report.model import Mesh, ReportObject, ReportRegion, ReportTable, annotated_value

__all__ = ["FigureOptions", "Mesh", "ReportObject", "ReportOptions", "ReportRegion",
           "ReportTable", "annotated_value", "object_figure", "object_png",
           "write_png", "write_report"]
