"""robocell cell_sim."""
