"""The skill store over real Zenoh after crashes and disk damage: it starts, serves what is intact,
quarantines the rest under names that never collide, and detects a flipped bit in any MCAP chunk."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader

from robocell.schemas import Demonstration
from robocell.schemas.errors import NotFoundError, ServiceError
from robocell.services.storage import demo_bytes
from tests.helpers import running_stack, synthetic_demonstration


def store_dir(tmp_path):
    """The data directory start_stack gives the skill store."""
    return tmp_path / "store"


def quarantined(tmp_path) -> dict[str, str]:
    """Quarantined file name -> its reason text."""
    directory = store_dir(tmp_path) / "quarantine"
    return {
        path.name: path.with_name(path.name + ".reason.txt").read_text()
        for path in sorted(directory.glob("*"))
        if not path.name.endswith(".reason.txt")
    }


def wide_demo(demo_id: str, n: int = 4000) -> Demonstration:
    """A demonstration large enough that its samples fill MCAP chunks of their own (~1.4 MB file)."""
    positions = np.random.default_rng(0).normal(size=(n, 16))
    return Demonstration(skill="pick", demo_id=demo_id, times=np.linspace(0.0, 10.0, n), positions=positions)


def flip_bit_in_last_chunk(path) -> None:
    """Flip one bit inside the last chunk: samples only, never the chunk of the whole demonstration."""
    data = bytearray(path.read_bytes())
    chunks = make_reader(io.BytesIO(bytes(data))).get_summary().chunk_indexes
    assert len(chunks) >= 2
    last = chunks[-1]
    data[last.chunk_start_offset + last.chunk_length // 2] ^= 0x04
    path.write_bytes(bytes(data))


def test_quarantine_names_of_look_alike_paths_do_not_collide(tmp_path):
    for skill, name in (("a", "b-c.mcap"), ("a-b", "c.mcap")):
        (store_dir(tmp_path) / "demos" / skill).mkdir(parents=True)
        (store_dir(tmp_path) / "demos" / skill / name).write_bytes(b"not an mcap " + skill.encode())
    with running_stack(tmp_path, processes=False) as (_stack, client):
        assert client.list_demos("a") == [] and client.list_demos("a-b") == []
        client.put_demo(synthetic_demonstration(0))
    reasons = quarantined(tmp_path)
    assert len(reasons) == 2, reasons
    assert {reason.splitlines()[0].split("/demos/")[1] for reason in reasons.values()} == {"a/b-c.mcap", "a-b/c.mcap"}


def test_a_complete_temp_file_next_to_a_damaged_final_file_replaces_it(tmp_path):
    demo = synthetic_demonstration(1)
    skill_dir = store_dir(tmp_path) / "demos" / "pick"
    skill_dir.mkdir(parents=True)
    data = bytearray(demo_bytes(demo))
    data[len(data) // 2] ^= 0xFF
    (skill_dir / f"{demo.demo_id}.mcap").write_bytes(bytes(data))
    (skill_dir / f".{demo.demo_id}.mcap.0123456789ab.tmp").write_bytes(demo_bytes(demo))
    with running_stack(tmp_path, processes=False) as (_stack, client):
        assert client.get_demo("pick", demo.demo_id) == demo
    (reason,) = quarantined(tmp_path).values()
    assert f"{demo.demo_id}.mcap" in reason and "replaced by the complete" in reason


def test_a_flipped_bit_in_a_samples_chunk_is_detected_when_read_and_at_start(tmp_path):
    with running_stack(tmp_path, processes=False) as (_stack, client):
        for demo_id in ("w1", "w2"):
            client.put_demo(wide_demo(demo_id))
        flip_bit_in_last_chunk(store_dir(tmp_path) / "demos" / "pick" / "w1.mcap")
        with pytest.raises(ServiceError) as caught:
            client.get_demo("pick", "w1")
        assert (caught.value.code, caught.value.field, caught.value.value) == ("corrupt_record", "demo_id", "'w1'")
        assert [s.demo_id for s in client.list_demos("pick")] == ["w2"]
        with pytest.raises(ServiceError) as caught:
            client.get_demo("pick", "w1")
        assert caught.value.code == NotFoundError.code
        flip_bit_in_last_chunk(store_dir(tmp_path) / "demos" / "pick" / "w2.mcap")
    with running_stack(tmp_path, processes=False) as (stack, client):
        assert client.list_demos("pick") == []
        assert len(stack.in_process["skill_store"][1].repository.report.quarantined) == 1
    reasons = quarantined(tmp_path)
    assert len(reasons) == 2 and all("crc validation failed" in r for r in reasons.values()), reasons
