"""Reference data: the paper's Tables 1, 2 and 3 (see README.md for provenance)."""
