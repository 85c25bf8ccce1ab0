"""One module per pipeline stage; each exposes ``STAGE`` (a StageSpec) and its params dataclass."""
