"""Running a sweep: Ray, planning and packing, the scheduling loop, worker processes,
the sweep folder (manifest), MLflow tracking and fault points."""
