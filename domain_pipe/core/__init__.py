"""The project's base: errors and exit codes, threads, the graph file, what enters every key
(``PROJECT``), and the stacked layers shared by agents and dynamics."""
