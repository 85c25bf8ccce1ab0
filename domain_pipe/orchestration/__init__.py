"""Orchestration above the stages: what a command plans (``workflows``), grids (``sweep``),
where cells run (``executors``), and the store's contents as rows (``catalog``)."""
