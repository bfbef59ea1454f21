"""ROS 2 interface definitions robocell ships (robocell_msgs: .msg and .srv files a ROS workspace builds)."""

from pathlib import Path

#: The robocell_msgs package folder (package.xml, CMakeLists.txt, msg/, srv/).
ROBOCELL_MSGS_DIR = Path(__file__).resolve().parent / "robocell_msgs"
