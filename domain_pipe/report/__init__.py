"""Tables and figures built from artifacts (matplotlib's object API: no pyplot global state)."""
