"""Reading a sweep: results, tables, claims, effort-matched comparisons, figures and the
report page."""
