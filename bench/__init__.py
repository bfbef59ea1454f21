"""robocell.bench: the benchmark harnesses behind `robocell bench ...`.

Each module runs one benchmark and returns plain dicts of measured figures; the command modules under
robocell/commands only parse arguments, print and write JSON. Nothing here asserts a figure.

- paper: the paper's Table 1 and the per-via-point timing (`bench table1`, `bench viapoints`);
- services: recovery latency and load over loopback Zenoh with the services as processes
  (`bench latency`, `bench load`);
- faults: kill -9 a service or close the router and count what is still served (`bench faults`);
- cell: generated obstacle scenarios in the PyBullet cell, per method (`bench cell`; extra `sim`).
"""
