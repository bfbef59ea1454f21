"""robocell against installed peer libraries on the steps both do, in one process, interleaved: GMM fit and
GMR against ``gmr``, ProMP conditioning against ``movement_primitives``. Each peer runs on the same aligned
demos (RAIL participant 1 by default); a peer that is not installed is reported as missing. The caller pins
BLAS to one thread.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

from robocell.lfd.align import align_demos
from robocell.lfd.demos import load_demo_dir
from robocell.lfd.gmm import fit_gmm, gmr, gmr_mean
from robocell.lfd.promp import condition_promp, fit_promp, predict_promp

#: Peer packages by import name, with the pip name of the `robocell[peers]` extra.
PEERS = {"gmr": "gmr", "movement_primitives": "movement-primitives"}


def installed_peers() -> dict[str, bool]:
    return {name: importlib.util.find_spec(name) is not None for name in PEERS}


def best_ms(run, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - started)
    return 1e3 * best


def interleaved(runs: dict, repeats: int) -> dict[str, float]:
    """Best milliseconds of each of ``runs`` (name -> callable), taking turns so that load hits all alike."""
    best = dict.fromkeys(runs, np.inf)
    for _ in range(repeats):
        for name, run in runs.items():
            best[name] = min(best[name], best_ms(run, 1))
    return best


def peers(data_dir: str | Path, n_demos: int = 5, n_points: int = 100, n_components: int = 4, repeats: int = 20):
    """Time every step a peer also does; returns {"steps": {step: {"robocell": ms, peer: ms, ...}}, "ratios":
    {step: robocell / fastest peer}, "target_met": every ratio <= 1, "missing": [peer, ...], "rows": M N}."""
    aligned = align_demos(load_demo_dir(data_dir, limit=n_demos), n_points=n_points)
    data, times, demos = aligned.stacked(), aligned.times, aligned.positions
    available = installed_peers()
    steps = {}
    ours = fit_gmm(data, n_components)
    gmm_runs = {"robocell": lambda: fit_gmm(data, n_components)}
    gmr_runs = {"robocell": lambda: gmr_mean(ours, times), "robocell (mean + covariance)": lambda: gmr(ours, times)}
    if available["gmr"]:
        from gmr import GMM as PeerGMM

        def peer_fit():
            return PeerGMM(n_components, random_state=0).from_samples(data)

        peer = peer_fit()
        gmm_runs["gmr"] = peer_fit
        gmr_runs["gmr"] = lambda: peer.predict(np.array([0]), times[:, None])
    steps[f"GMM fit (K = {n_components}, {data.shape[0]} rows)"] = interleaved(gmm_runs, repeats)
    steps[f"GMR mean at {times.size} times"] = interleaved(gmr_runs, repeats)

    promp = fit_promp(times, demos, duration=aligned.duration)
    via_t = np.array([0.5 * aligned.duration])
    via_y = demos.mean(axis=0)[times.size // 2][None] + 0.01
    via_cov = 1e-6 * np.eye(demos.shape[2])[None]
    promp_runs = {"robocell": lambda: predict_promp(condition_promp(promp, via_t, via_y, via_cov), times)}
    if available["movement_primitives"]:
        from movement_primitives.promp import ProMP

        phase = times / aligned.duration
        peer_promp = ProMP(n_dims=demos.shape[2], n_weights_per_dim=promp.n_basis)
        peer_promp.imitate(np.tile(phase, (demos.shape[0], 1)), demos)

        def peer_condition():
            conditioned = peer_promp.condition_position(via_y[0], via_cov[0], t=0.5, t_max=1.0)
            return conditioned.mean_trajectory(phase), conditioned.var_trajectory(phase)

        promp_runs["movement_primitives"] = peer_condition
    steps[f"ProMP conditioning on 1 via-point + trajectory at {times.size} times"] = interleaved(promp_runs, repeats)
    ratios = peer_ratios(steps)
    return {
        "rows": int(data.shape[0]),
        "steps": steps,
        "ratios": ratios,
        "target_met": bool(ratios) and all(r <= 1.0 for r in ratios.values()),
        "missing": [PEERS[name] for name, ok in available.items() if not ok],
    }


def peer_ratios(steps: dict) -> dict[str, float]:
    """robocell's time over the fastest peer's, per step that a peer also timed (the entry named exactly
    "robocell"; the target is every ratio <= 1)."""
    out = {}
    for step, times in steps.items():
        peer_times = [ms for name, ms in times.items() if not name.startswith("robocell")]
        if peer_times:
            out[step] = times["robocell"] / min(peer_times)
    return out
