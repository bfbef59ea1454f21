"""robocell.bench: the benchmark harnesses behind `robocell bench ...`.

Each module runs one benchmark and returns plain dicts of measured figures; the command modules under
robocell/commands only parse arguments, print and write JSON. Nothing here asserts a figure.
"""
