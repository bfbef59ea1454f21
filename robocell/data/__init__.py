"""Data shipped with robocell.

RAIL_P01_DIR: participant 1 of the RAIL LfD benchmark (Rana et al., ICRA 2020), one folder per task of
``t,x,y,z,qx,qy,qz,qw`` CSV demonstrations; see its README for provenance, citation and terms of use.
"""
from pathlib import Path

RAIL_P01_DIR = Path(__file__).resolve().parent / "rail_p01"
