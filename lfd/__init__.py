"""robocell.lfd: learning from demonstration, pure functions over numpy arrays (no I/O but CSV loading)."""
