"""Studies: many runs instead of one.

`formation sweep` and `formation paper --seeds`: a plan (grid × methods × seeds, validated up
front: plan), each run in-process on a worker and reduced to one row of metrics (worker), the
runs spread over a local process pool or a Dask cluster (executors), the rows kept in a table
appended as runs finish, so that a stopped sweep resumes (table), and the statistics, figures
and reports made from the table (stats, figures, sweep, paper).
"""
