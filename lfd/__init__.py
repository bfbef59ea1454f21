"""lfd: learning from demonstration, pure functions over numpy arrays.

File I/O only in lfd.demos (demonstrations), lfd.kinematics (a URDF) and lfd.plots (figures).
"""
