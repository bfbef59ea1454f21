"""robocell schemas."""
