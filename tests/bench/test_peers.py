"""`robocell bench peers`: its JSON, and the gmr peer as an independent reference for robocell's GMR."""

import json

import numpy as np
import pytest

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
    assert "GMM fit" in capsys.readouterr().out


def test_gmr_mean_equals_the_gmr_package_on_the_same_mixture():
    peer = pytest.importorskip("gmr")
    aligned = align_demos(load_demo_dir(RAIL_P01_DIR / "reaching", limit=5))
    ours = fit_gmm(aligned.stacked(), 4)
    theirs = peer.GMM(4, priors=ours.weights, means=ours.means, covariances=ours.covariances)
    expected = theirs.predict(np.array([0]), aligned.times[:, None])
    np.testing.assert_allclose(gmr_mean(ours, aligned.times), expected, rtol=1e-10, atol=1e-12)
