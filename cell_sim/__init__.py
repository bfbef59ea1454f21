"""cell_sim: the PyBullet bin-picking cell (Kinova Gen3 lite), its scripted demonstrator, collision anomaly
detection and recovery. Kept light: importing the package does not load pybullet."""

#: Where recovery via-points come from: a corrective demonstration (as in the paper) or the obstacle's geometry.
VIA_SOURCES = ("corrective", "geometry")
