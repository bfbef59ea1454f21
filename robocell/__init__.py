"""robocell: command line and shipped data."""
