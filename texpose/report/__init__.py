"""HTML reports of runs (texpose.report.html)."""
