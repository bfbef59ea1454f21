"""A picture of a run's 3D scene, drawn with matplotlib from the run log's own channels.

It shows what Foxglove's 3D panel shows for the same file (cell_sim.runlog): the cell's boxes
(runlog.cell_boxes of the logged scenario), the cameras' estimated obstacles as outlines, the learned and
the recovered paths with their 2-sigma band, the via-points, the contacts and the executed tool path.
`robocell demo` writes it as scene.png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from robocell.cell_sim import runlog
from robocell.schemas import AnomalyEvent, RecoveryPath, RecoveryRequest
from robocell.services.foxglove_view import BAND_SIGMAS
from robocell.services.mcap_files import iter_bag

#: Camera elevation and azimuth, degrees: above the table, from the objects' side.
VIEW = (50.0, -110.0)


def _box_faces(size, centre, yaw) -> list[np.ndarray]:
    """The six faces (4, 3) of a box of ``size`` at ``centre`` turned by ``yaw`` about z."""
    half = np.asarray(size, float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    c, s = np.cos(yaw), np.sin(yaw)
    corners = corners @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + np.asarray(centre, float)
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    return [corners[f] for f in faces]


def read_scene(run_mcap: str | Path) -> dict:
    """What the scene is built from, read back from a run log's JSON channels."""
    scene: dict = {"paths": {}, "via_points": [], "contacts": [], "executed": {}, "estimates": []}
    for topic, _schema, data, _stamp in iter_bag(run_mcap):
        if topic == runlog.TOPIC_SCENARIO:
            scene["scenario"] = json.loads(data)
        elif topic in (runlog.TOPIC_NOMINAL_PATH, runlog.TOPIC_PATH):
            scene["paths"]["recovery" if topic == runlog.TOPIC_PATH else "nominal"] = RecoveryPath.from_payload(data)
        elif topic == runlog.TOPIC_REQUEST:
            scene["via_points"] = [v.position for v in RecoveryRequest.from_payload(data).via_points]
        elif topic == runlog.TOPIC_PERCEPTION:
            scene["estimates"] = json.loads(data)["estimates"]
        elif topic == runlog.TOPIC_ANOMALY:
            scene["contacts"] = AnomalyEvent.from_payload(data).contact_points
        elif topic == runlog.TOPIC_EXECUTED:
            sample = json.loads(data)
            scene["executed"].setdefault(sample["phase"], []).append(sample["actual"])
    return scene


def scene_figure(run_mcap: str | Path, out: str | Path) -> Path:
    """Draw the run's scene (isometric view) to ``out`` (PNG) and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    scene = read_scene(run_mcap)
    colors = runlog.SCENE_COLORS
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    for name, boxes in runlog.cell_boxes(scene["scenario"]).items():
        for size, centre, yaw, rgba in boxes:
            alpha = 0.25 if name == "table" else 0.6
            ax.add_collection3d(
                Poly3DCollection(_box_faces(size, centre, yaw), facecolor=(*rgba[:3], alpha), edgecolor=(0, 0, 0, 0.2))
            )
    for size, centre, yaw, rgba in runlog.estimated_boxes(scene["estimates"]):  # outlines over the true boxes
        ax.add_collection3d(
            Poly3DCollection(_box_faces(size, centre, yaw), facecolor=(0, 0, 0, 0), edgecolor=rgba[:3], linewidths=1.2)
        )
    if scene["estimates"]:
        ax.plot([], [], color=runlog.SCENE_COLORS["estimated_obstacles"][:3], label="estimated obstacles (cameras)")
    for phase, path in scene["paths"].items():
        mean = path.mean_array()[:, :3]
        std = np.sqrt(np.maximum(np.diagonal(path.covariance_array(), axis1=1, axis2=2), 0.0))[:, :3]
        ax.plot(*mean.T, color=colors[phase][:3], lw=2, label=f"{phase} path (mean)")
        for sign in (-1, 1):  # the band's vertical extent, where the arm meets the obstacle
            ax.plot(*(mean + sign * BAND_SIGMAS * std * [0, 0, 1]).T, color=colors[phase][:3], lw=0.6, ls="--")
    for phase, points in scene["executed"].items():
        color = colors.get(phase, colors["executed"])[:3]
        ax.plot(*np.asarray(points).T, color=color, lw=1, ls=":", alpha=0.9, label=f"executed ({phase})")
    if scene["via_points"]:
        ax.scatter(*np.asarray(scene["via_points"])[:, :3].T, color="k", s=30, label="via-points")
    if scene["contacts"]:
        ax.scatter(*np.asarray(scene["contacts"]).T, color="r", s=30, marker="x", label="contacts")
    ax.set(xlim=(-0.1, 0.6), ylim=(-0.4, 0.4), zlim=(-0.05, 0.5), xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
    ax.set_box_aspect((0.7, 0.8, 0.55))
    ax.view_init(elev=VIEW[0], azim=VIEW[1])
    if ax.get_legend_handles_labels()[0]:  # a run with no path or via-point has nothing to name
        ax.legend(loc="upper left", fontsize=7)
    ax.set_title(f"scene of {Path(run_mcap).name} (as in Foxglove's 3D panel)")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
