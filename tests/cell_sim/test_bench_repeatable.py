"""The cell benchmark is repeatable: one seed gives the same scenario and the very same recorded demos, and a
recording kept on disk is read back only when its values still hash to its digest."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robocell.bench.cell import load_recording, record_cell_demos, recording_path, save_recording, scenario_digest
from robocell.cell_sim.demonstrator import RecordedDemo, recording_digest, scripted_demonstrations
from robocell.cell_sim.scenario import Scenario, generate_scenario
from robocell.lfd.errors import InputError


def _assert_same(a: list[RecordedDemo], b: list[RecordedDemo]) -> None:
    assert [(d.name, d.object_index, d.placed) for d in a] == [(d.name, d.object_index, d.placed) for d in b]
    for x, y in zip(a, b):
        for field in ("times", "positions", "orientations"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))


def test_one_seed_records_the_very_same_demos_and_scenario(demos):
    again = scripted_demonstrations(Scenario(), count=2, seed=0)  # the session's recording began the same way
    _assert_same(again, list(demos[:2]))
    assert recording_digest(again) == recording_digest(demos[:2])
    assert generate_scenario(1001).to_dict() == generate_scenario(1001).to_dict()
    assert scenario_digest(generate_scenario(1001)) != scenario_digest(generate_scenario(1002))
    moved = RecordedDemo(again[0].name, again[0].times, again[0].positions + 1e-12, 0, True, again[0].orientations)
    assert recording_digest([moved]) != recording_digest(again[:1])


def test_a_cached_recording_is_read_back_and_a_changed_one_refused(demos, tmp_path):
    path = recording_path(tmp_path, 0, Scenario())
    save_recording(path, demos, {"seed": 0})
    recorded, info = record_cell_demos(0, tmp_path)  # read, not recorded again
    _assert_same(recorded, list(demos))
    assert info["source"] == str(path) and info["digest"] == recording_digest(demos)

    with np.load(path) as data:
        arrays = dict(data)
    arrays["positions1"] = arrays["positions1"] + 1e-9  # one value changed, the header kept
    np.savez(path, **arrays)
    with pytest.raises(InputError, match="do not match their digest") as err:
        load_recording(path)
    assert err.value.field == "demos_cache" and err.value.value == str(path)

    path.write_bytes(b"not an npz")
    with pytest.raises(InputError, match="cannot read") as err:
        record_cell_demos(0, tmp_path)
    assert err.value.field == "demos_cache"
    assert json.loads(json.dumps(info))["count"] == len(demos)
