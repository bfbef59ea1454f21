"""robocell services."""
