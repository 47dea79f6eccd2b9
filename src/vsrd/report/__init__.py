"""Visual reports: boxes on frames, rendered instance masks, bird's-eye views, diagnostics, and
one static HTML page per sequence (``vsrd visualize``)."""

from vsrd.report.build import ReportConfig, build_report

__all__ = ["ReportConfig", "build_report"]
