"""Every documented bound is enforced with a named error (the Limits table of docs/protocol.md)."""

import pytest

from robocell.lfd.errors import InputError
from robocell.schemas import Demonstration, RecoveryRequest, limits
from robocell.schemas.errors import LimitExceededError
from robocell.services import storage
from robocell.services.storage import SkillRepository
from tests.helpers import synthetic_demonstration


def test_demonstrations_per_skill_bound_is_enforced_and_nothing_accepted_is_lost(tmp_path, monkeypatch):
    # The real bound is 10,000 demonstrations; lower it so the test writes three real MCAP files, not 10,000.
    monkeypatch.setattr(storage, "MAX_DEMOS_PER_SKILL", 3)
    repo = SkillRepository(tmp_path)
    demos = [synthetic_demonstration(i) for i in range(4)]
    for demo in demos[:3]:
        repo.add_demo(demo)
    with pytest.raises(LimitExceededError) as caught:
        repo.add_demo(demos[3])
    assert caught.value.field == "skill" and "limit 3" in str(caught.value)
    reopened = SkillRepository(tmp_path)
    assert sorted(s.demo_id for s in reopened.demo_summaries("pick")) == sorted(d.demo_id for d in demos[:3])
    assert all(reopened.demo("pick", d.demo_id) == d for d in demos[:3])


def test_samples_per_demonstration_bound(tmp_path):
    n = limits.MAX_SAMPLES_PER_DEMO + 1
    data = {
        "skill": "pick",
        "demo_id": "long",
        "times": [i * 0.001 for i in range(n)],
        "positions": [[0.0, 0.0, 0.0]] * n,
    }
    with pytest.raises(InputError) as caught:
        Demonstration.from_data(data)
    assert caught.value.field in ("times", "positions")


def test_via_points_per_request_bound():
    via = [{"t": i * 0.01, "position": [0, 0, 0]} for i in range(limits.MAX_VIA_POINTS + 1)]
    with pytest.raises(InputError) as caught:
        RecoveryRequest.from_data({"skill": "pick", "via_points": via})
    assert caught.value.field == "via_points"
