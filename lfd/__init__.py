"""lfd: learning from demonstration, pure functions over numpy arrays (file I/O only in lfd.demos and lfd.plots)."""
