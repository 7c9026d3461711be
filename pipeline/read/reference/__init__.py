"""Reference data: the paper's Table 1 and Table 3 (see README.md for provenance)."""
