"""The skill store's files: MCAP demonstrations, JSON model versions, durable writes, crash leftovers."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from robocell.schemas import Demonstration, SkillModel
from robocell.schemas.base import Encoded
from robocell.schemas.errors import ConflictError, CorruptRecordError, NotFoundError
from robocell.services.mcap_files import DEMO_TOPIC, SAMPLE_TOPIC, read_demo_mcap
from robocell.services.storage import SkillRepository, demo_bytes, model_file_name
from tests.helpers import synthetic_demonstration


def model_record(version: int, skill: str = "pick", lengthscale: float = 0.1) -> SkillModel:
    return SkillModel(
        skill=skill,
        version=version,
        created_unix=1.0,
        demo_ids=["d0000", "d0001"],
        n_components=1,
        dim=3,
        kernels=["se"],
        lengthscales=[lengthscale],
        noise=[1e-6] * 3,
        time_range=(0.0, 2.0),
        n_points=100,
        parameters={"duration": 2.0, "kernels": ["se"], "lengthscales": [lengthscale], "noise": [1e-6] * 3},
    )


def test_a_stored_demo_is_sent_as_its_stored_payload(tmp_path):
    repo = SkillRepository(tmp_path)
    demo = synthetic_demonstration(1)
    repo.add_demo(demo)
    reply = repo.demo_reply("pick", demo.demo_id)
    assert isinstance(reply, Encoded) and reply.schema is Demonstration
    assert reply.payload == demo.to_payload() and Demonstration.from_payload(reply.payload) == demo


def test_demo_file_is_an_mcap_with_json_schema_channels(tmp_path):
    repo = SkillRepository(tmp_path)
    demo = synthetic_demonstration(1)
    repo.add_demo(demo)
    path = repo.demo_path("pick", demo.demo_id)
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        messages = list(reader.iter_messages())
    topics = [channel.topic for _schema, channel, _message in messages]
    assert topics.count(DEMO_TOPIC) == 1 and topics.count(SAMPLE_TOPIC) == len(demo.times)
    whole = next(m for _s, c, m in messages if c.topic == DEMO_TOPIC)
    assert Demonstration.from_payload(whole.data) == demo
    samples = [json.loads(m.data) for _s, c, m in messages if c.topic == SAMPLE_TOPIC]
    assert [s["position"] for s in samples] == demo.positions
    assert read_demo_mcap(path) == demo


def test_add_list_get_and_restart(tmp_path):
    repo = SkillRepository(tmp_path)
    demos = [synthetic_demonstration(i) for i in range(4)]
    for demo in demos:
        assert not repo.add_demo(demo).duplicate
    for version in (1, 2):
        repo.add_model(model_record(version, lengthscale=0.1 * version))
    again = SkillRepository(tmp_path)
    assert again.report.demos == 4 and again.report.models == 2 and not again.report.quarantined
    assert [s.demo_id for s in again.demo_summaries("pick")] == [d.demo_id for d in demos]
    assert all(again.demo("pick", d.demo_id) == d for d in demos)
    assert again.model("pick").version == 2
    assert again.model("pick", 1) == model_record(1, lengthscale=0.1)
    assert again.model_versions("pick") == [1, 2]


def test_nothing_is_overwritten(tmp_path):
    repo = SkillRepository(tmp_path)
    demo = synthetic_demonstration(1)
    repo.add_demo(demo)
    assert repo.add_demo(demo).duplicate  # a retried send is fine
    changed = Demonstration.from_data({**demo.model_dump(), "source": "someone else"})
    with pytest.raises(ConflictError) as caught:
        repo.add_demo(changed)
    assert caught.value.field == "demo_id"
    assert SkillRepository(tmp_path).demo("pick", demo.demo_id) == demo
    repo.add_model(model_record(1))
    with pytest.raises(ConflictError):
        repo.add_model(model_record(1, lengthscale=0.3))
    assert repo.model("pick", 1) == model_record(1)


def test_a_demonstration_of_another_dimension_than_its_skills_is_refused(tmp_path):
    # One 1-D demonstration among 3-D ones locked the skill's training until 50 newer demos pushed it out.
    repo = SkillRepository(tmp_path)
    repo.add_demo(synthetic_demonstration(1))
    flat = Demonstration(skill="pick", demo_id="flat", times=[0.0, 1.0, 2.0], positions=[[0.0], [1.0], [2.0]])
    with pytest.raises(ConflictError) as caught:
        repo.add_demo(flat)
    assert (caught.value.field, caught.value.value) == ("positions", 1) and "3-D" in caught.value.message
    assert [s.demo_id for s in repo.demo_summaries("pick")] == [synthetic_demonstration(1).demo_id]
    assert repo.add_demo(flat.model_copy(update={"skill": "other"})).demo_id == "flat"  # a skill of its own
    # A store written before the check may hold a stray dimension (here sorting first): the skill's own
    # dimension is still taken after a restart.
    stray = repo.demo_path("pick", "a-stray")
    stray.write_bytes(demo_bytes(flat.model_copy(update={"demo_id": "a-stray"})))
    restarted = SkillRepository(tmp_path)
    assert restarted.add_demo(synthetic_demonstration(2)).demo_id == synthetic_demonstration(2).demo_id


def test_a_quarantined_latest_model_gives_way_and_its_version_stays_taken(tmp_path):
    # A damaged latest file: latest and ?versions agree on the newest readable version, the next training
    # gets a new number (it reused 2, and latest kept answering the old 2), also after a restart.
    repo = SkillRepository(tmp_path)
    repo.add_model(model_record(1))
    repo.add_model(model_record(2))
    (repo.model_dir / "pick" / model_file_name(2)).write_text("{damaged")
    with pytest.raises(CorruptRecordError) as caught:
        repo.model("pick", 2)
    assert caught.value.code == "corrupt_record"
    assert repo.model_versions("pick") == [1] and repo.model("pick").version == 1
    assert repo.next_model_version("pick") == 3
    for store in (repo, SkillRepository(tmp_path)):  # the quarantined file keeps its number across restarts
        assert store.next_model_version("pick") == 3 and store.model("pick").version == 1
    repo.add_model(model_record(3, lengthscale=0.2))
    assert repo.model("pick") == model_record(3, lengthscale=0.2)
    with pytest.raises(ConflictError):
        repo.add_model(model_record(2, lengthscale=0.3))
    (repo.model_dir / "pick" / model_file_name(1)).write_text("{damaged")
    (repo.model_dir / "pick" / model_file_name(3)).write_text("{damaged")
    fresh = SkillRepository(tmp_path)
    assert fresh.model_versions("pick") == [] and fresh.next_model_version("pick") == 4
    with pytest.raises(NotFoundError):
        fresh.model("pick")


def test_unknown_items(tmp_path):
    repo = SkillRepository(tmp_path)
    with pytest.raises(NotFoundError) as caught:
        repo.model("nope")
    assert caught.value.field == "skill"
    repo.add_demo(synthetic_demonstration(1))
    with pytest.raises(NotFoundError) as caught:
        repo.demo("pick", "missing")
    assert caught.value.field == "demo_id"
    repo.add_model(model_record(1))
    with pytest.raises(NotFoundError) as caught:
        repo.model("pick", 7)
    assert caught.value.field == "version" and caught.value.value == 7
    assert repo.demo_summaries("nope") == []


def test_crash_leftovers_are_recovered_or_quarantined(tmp_path):
    repo = SkillRepository(tmp_path)
    kept = synthetic_demonstration(0)
    repo.add_demo(kept)
    skill_dir = repo.demo_dir / "pick"
    # A complete temp file (crash after fsync, before link): recovered, though never acknowledged.
    complete = synthetic_demonstration(1)
    (skill_dir / f".{complete.demo_id}.mcap.aaaa.tmp").write_bytes(demo_bytes(complete))
    # A half-written temp file: quarantined.
    half = demo_bytes(synthetic_demonstration(2))
    (skill_dir / f".{synthetic_demonstration(2).demo_id}.mcap.bbbb.tmp").write_bytes(half[: len(half) // 2])
    # A final file damaged on disk: quarantined, never served.
    damaged = synthetic_demonstration(3)
    data = bytearray(demo_bytes(damaged))
    data[len(data) // 2] ^= 0xFF
    (skill_dir / f"{damaged.demo_id}.mcap").write_bytes(bytes(data))
    # A half-written model temp file, and a leftover duplicate of a stored model.
    model_dir = repo.model_dir / "pick"
    repo.add_model(model_record(1))
    (model_dir / f".{model_file_name(2)}.cccc.tmp").write_bytes(model_record(2).to_payload()[:50])
    (model_dir / f".{model_file_name(1)}.dddd.tmp").write_bytes(model_record(1).to_payload())

    again = SkillRepository(tmp_path)
    assert [p.name for p in again.report.recovered] == [f"{complete.demo_id}.mcap"]
    assert len(again.report.quarantined) == 3
    assert sorted(s.demo_id for s in again.demo_summaries("pick")) == [kept.demo_id, complete.demo_id]
    assert again.demo("pick", complete.demo_id) == complete
    with pytest.raises(NotFoundError):
        again.demo("pick", damaged.demo_id)
    assert again.model_versions("pick") == [1]
    reasons = sorted(again.quarantine_dir.glob("*.reason.txt"))
    assert len(reasons) == 3 and all(r.read_text().strip() for r in reasons)
    assert not list(tmp_path.glob("*/*/.*.tmp"))
    # Starting again finds the same state and nothing new to fix.
    third = SkillRepository(tmp_path)
    assert (third.report.demos, third.report.models, third.report.recovered, third.report.quarantined) == (2, 1, [], [])


def test_a_file_whose_content_disagrees_with_its_name_is_quarantined(tmp_path):
    repo = SkillRepository(tmp_path)
    demo = synthetic_demonstration(1)
    (repo.demo_dir / "pick").mkdir(parents=True)
    (repo.demo_dir / "pick" / "other.mcap").write_bytes(demo_bytes(demo))
    again = SkillRepository(tmp_path)
    assert again.report.demos == 0 and len(again.report.quarantined) == 1
