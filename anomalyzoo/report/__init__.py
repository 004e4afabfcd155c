"""Results: metrics.json, scores.csv, report.md, figures and sweep summaries."""
