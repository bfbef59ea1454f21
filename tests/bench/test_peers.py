"""`robocell bench peers`: its JSON, and the gmr peer as an independent reference for robocell's GMR."""

import json

import numpy as np
import pytest

from robocell.bench.peers import peer_ratios
from robocell.cli import main
from robocell.data import RAIL_P01_DIR
from robocell.lfd.align import align_demos
from robocell.lfd.demos import load_demo_dir
from robocell.lfd.gmm import fit_gmm, gmr_mean


def test_peers_times_every_step_beside_the_installed_peers(tmp_path, capsys):
    out = tmp_path / "peers.json"
    assert main(["bench", "peers", "--repeats", "1", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["rows"] == 500 and len(result["steps"]) == 3
    installed = {"gmr", "movement-primitives"} - set(result["missing"])
    for times in result["steps"].values():
        assert times["robocell"] > 0
    named = {name for times in result["steps"].values() for name in times}
    assert ("gmr" in named) == ("gmr" in installed)
    assert ("movement_primitives" in named) == ("movement-primitives" in installed)
    with_peer = {step for step, times in result["steps"].items() if any(not n.startswith("robocell") for n in times)}
    assert set(result["ratios"]) == with_peer
    assert result["target_met"] == (bool(result["ratios"]) and max(result["ratios"].values()) <= 1.0)
    assert "GMM fit" in capsys.readouterr().out


def test_peer_ratios_take_the_fastest_peer_and_skip_steps_without_one():
    steps = {"a": {"robocell": 2.0, "robocell (more)": 9.0, "p": 4.0, "q": 1.0}, "b": {"robocell": 1.0}}
    assert peer_ratios(steps) == {"a": 2.0}


def test_gmr_mean_equals_the_gmr_package_on_the_same_mixture():
    peer = pytest.importorskip("gmr")
    aligned = align_demos(load_demo_dir(RAIL_P01_DIR / "reaching", limit=5))
    ours = fit_gmm(aligned.stacked(), 4)
    theirs = peer.GMM(4, priors=ours.weights, means=ours.means, covariances=ours.covariances)
    expected = theirs.predict(np.array([0]), aligned.times[:, None])
    np.testing.assert_allclose(gmr_mean(ours, aligned.times), expected, rtol=1e-10, atol=1e-12)
