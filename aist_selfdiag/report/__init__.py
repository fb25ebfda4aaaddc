"""The run's report (report.json, report.md), its figures and the report process. Ground
side: it reads the truth only for the "error against truth" columns."""
