"""`robocell record` records the conversation: the services' tap copies of every query and reply, over
real Zenoh, read back with the mcap reader, and demonstrations imported back from the recording by role."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from robocell.schemas import ErrorReply, RecoveryPath, RecoveryRequest, TrainReply, TrainRequest
from robocell.schemas.errors import ServiceError
from robocell.services.foxglove_view import SCENE_TOPIC
from robocell.services.importer import demonstrations_from_path
from robocell.services.mcap_files import CORRECTIVE_DEMO_TOPIC, McapLog
from robocell.services.recorder import Recorder
from tests.helpers import synthetic_demonstration


def channels_of(path) -> dict[str, tuple[str | None, list[bytes]]]:
    """topic -> (schema name, payloads) of an MCAP file."""
    out: dict[str, tuple[str | None, list[bytes]]] = {}
    with path.open("rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            out.setdefault(channel.topic, (schema.name if schema else None, []))[1].append(message.data)
    return out


def on_keys_under(path, key: str) -> list[bytes]:
    """Payloads logged on ``key`` or any key below it, in log order."""
    with path.open("rb") as stream:
        found = [
            (message.log_time, message.data)
            for _, channel, message in make_reader(stream).iter_messages()
            if channel.topic == key or channel.topic.startswith(key + "/")
        ]
    return [data for _, data in sorted(found, key=lambda item: item[0])]


def test_recorder_captures_queries_and_replies_and_the_demos_import_back(stack, tmp_path):
    stack_, client = stack
    keys = client.keys
    recorder = Recorder(client.session, tmp_path / "rec.mcap", keys.everything, keys)
    time.sleep(0.3)  # the recorder's subscriber reaches the router
    demos = [synthetic_demonstration(i, "pick", n=25) for i in range(3)]
    for demo in demos:
        client.put_demo(demo)
    client.list_demos("pick")
    client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False, n_points=30))
    path = client.recover(RecoveryRequest(skill="pick", n_points=20, learned_path=True))
    packed = client.recover(RecoveryRequest(skill="pick", n_points=20, learned_path=True, reply_encoding="packed"))
    with pytest.raises(ServiceError):
        client.recover(RecoveryRequest(skill="nothing", learned_path=True))
    time.sleep(0.5)  # the last tap copies arrive
    recorder.close()

    channels = channels_of(tmp_path / "rec.mcap")
    with (tmp_path / "rec.mcap").open("rb") as stream:
        described = make_reader(stream).get_summary().channels.values()
    assert described and all(c.metadata["clock"] == "wall" for c in described)
    root = keys.root
    ingest = f"{root}/tap/skill_store/query/ingest/demos/pick/{demos[0].demo_id}"
    assert channels[ingest][0] == "robocell.Demonstration"
    assert channels[f"{root}/tap/skill_store/reply/ingest/demos/pick/{demos[0].demo_id}"][0] == "robocell.StoreAck"
    listing = [t for t in channels if t.startswith(f"{root}/tap/skill_store/query/demos/pick/~any")]
    assert listing, sorted(channels)
    assert channels[f"{root}/tap/learner/query/learner/train"][0] == "robocell.TrainRequest"
    (reply,) = channels[f"{root}/tap/learner/reply/learner/train"][1]
    assert TrainReply.from_payload(reply).demo_ids == [d.demo_id for d in demos]
    # A request goes to one replica's own key (recovery/plan/<replica>) or to the shared plan key; after
    # an error reply the client asks again on the shared key with the same request id.
    requests = [
        RecoveryRequest.from_payload(r)
        for r in on_keys_under(tmp_path / "rec.mcap", f"{root}/tap/recovery/query/recovery/plan")
    ]
    asked = list(dict.fromkeys((r.request_id, r.skill) for r in requests))
    assert [skill for _, skill in asked] == ["pick", "nothing"], requests
    # The packed reply's tap copy names its schema: the recorder logs it as the same RecoveryPath.
    answered, answered_packed = on_keys_under(tmp_path / "rec.mcap", f"{root}/tap/recovery/reply/recovery/plan")
    assert RecoveryPath.from_payload(answered).mean.tolist() == path.mean.tolist()
    assert RecoveryPath.from_payload(answered_packed).mean.tolist() == packed.mean.tolist() == path.mean.tolist()
    errors = on_keys_under(tmp_path / "rec.mcap", f"{root}/tap/recovery/error/recovery/plan")
    assert errors and {ErrorReply.from_payload(e).code for e in errors} == {"not_found"}

    # The 3D panel's view of the conversation: the last scene holds every demo, the path and its band.
    with (tmp_path / "rec.mcap").open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        scenes = [proto for *_, proto in reader.iter_decoded_messages(topics=[SCENE_TOPIC])]
    entities = {e.id: e for e in scenes[-1].entities}
    for demo in demos:
        (line,) = entities[f"demonstration/pick/{demo.demo_id}"].lines
        np.testing.assert_allclose([(p.x, p.y, p.z) for p in line.points], demo.positions)
    shown = entities["recovery_path/pick"]
    np.testing.assert_allclose([(p.x, p.y, p.z) for p in shown.lines[0].points], path.mean)
    assert len(shown.spheres) == len(range(0, len(path.mean), 5))  # the band, every fifth point

    imported = demonstrations_from_path(tmp_path / "rec.mcap", "again")
    assert [d.demo_id for d in imported] == [d.demo_id for d in demos]  # once each, in the order sent
    assert [d.positions for d in imported] == [d.positions for d in demos] and {d.skill for d in imported} == {"again"}


def test_a_run_log_imports_its_ordinary_demonstrations_once_and_correctives_when_asked(tmp_path):
    ordinary, corrective = synthetic_demonstration(1), synthetic_demonstration(2)
    marked = synthetic_demonstration(3).model_copy(update={"metadata": {"role": "corrective"}})
    with (tmp_path / "run.mcap").open("wb") as stream:
        log = McapLog(stream)
        log.demonstration(ordinary, 1)
        log.demonstration(ordinary, 10)  # read back again later in the same file: imported once
        log.demonstration(corrective, 10**9, CORRECTIVE_DEMO_TOPIC)
        log.demonstration(marked, 2 * 10**9)  # on the ordinary topic, but its metadata says corrective
        log.finish()
    run = tmp_path / "run.mcap"
    assert [d.demo_id for d in demonstrations_from_path(run, "s")] == [ordinary.demo_id]
    everything = demonstrations_from_path(run, "s", with_corrective=True)
    assert [d.demo_id for d in everything] == [ordinary.demo_id, corrective.demo_id, marked.demo_id]


def test_a_service_copies_onto_its_taps_only_while_a_subscriber_matches_them(router):
    """The tap's matching status over real Zenoh: nobody recording (or a subscriber elsewhere) means no
    copies; a recorder's ``tap/**`` or a subscription to this service's replies alone turns them on."""
    import zenoh

    from robocell.services.runtime import Tap
    from robocell.services.zenoh_session import Keys, zenoh_config

    _router, endpoint = router
    keys = Keys("cell1")

    def settles(tap: Tap, expected: bool) -> bool:
        deadline = time.monotonic() + 5.0
        while tap.recorded() != expected and time.monotonic() < deadline:
            time.sleep(0.02)
        return tap.recorded() == expected

    with zenoh.open(zenoh_config(connect=[endpoint])) as service, zenoh.open(zenoh_config(connect=[endpoint])) as other:
        tap = Tap(service, keys, "recovery")
        time.sleep(0.2)
        assert not tap.recorded()
        elsewhere = other.declare_subscriber(keys.all_demos, lambda sample: None)
        another_service = other.declare_subscriber(f"{keys.root}/tap/learner/**", lambda sample: None)
        time.sleep(0.3)
        assert not tap.recorded()
        for key in (keys.tap(), f"{keys.root}/tap/recovery/reply/**"):
            subscriber = other.declare_subscriber(key, lambda sample: None)
            assert settles(tap, True), key
            subscriber.undeclare()
            assert settles(tap, False), key
        elsewhere.undeclare()
        another_service.undeclare()
        tap.matching_listener.undeclare()
        tap.listening.undeclare()
        assert not tap.recorded()  # closing: the last status Zenoh told, never an error
