"""`dcwm sweep`: tasks × seeds × stages as a grid of Ray tasks, resumable, with one report.

The top library layer: it orchestrates `collect`, `training` and `evaluation`, and nothing below imports it.
`spec` reads and checks a grid (before anything starts), `jobs` runs one (task, seed, stage) in a process,
`runner` schedules the grid on Ray, `report` turns finished jobs into a table, a CSV and a plot.
"""
