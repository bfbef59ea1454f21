"""Wrote the files beside it with the code of commit d27ea70 (schema version 1); kept as their provenance.

Run again today it writes the current schema version, not version 1: the committed files are the fixture.
``python tests/data/schema_v1/generate.py`` from the repository root.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from robocell.lfd.skill import learn_skill, plan
from robocell.schemas import ALL_MESSAGES, AnomalyEvent, ErrorReply, RecoveryRequest, ViaPoint
from robocell.schemas.messages import DemoSummary, ModelIndex, StoreAck, TrainReply, TrainRequest
from robocell.services.convert import demo_of, recovery_path_of, skill_model_of
from robocell.services.storage import SkillRepository
from tests.helpers import rail_demonstrations

HERE = Path(__file__).resolve().parent


def main() -> None:
    demos = rail_demonstrations("reaching", limit=3)
    demos = [d.model_copy(update={"times": d.times[::20], "positions": d.positions[::20]}) for d in demos]
    # One demonstration with orientations (the field exists in version 1 but nothing fills it), two without.
    quats = np.tile([0.0, 1.0, 0.0, 0.0], (len(demos[0].times), 1))
    demos[0] = demos[0].model_copy(update={"orientations": quats.tolist()})
    request = TrainRequest(skill="reaching", n_components=2, n_points=20, fit_hyperparameters=False)
    skill, stats = learn_skill([demo_of(d) for d in demos], n_components=2, n_points=20, optimise_hyperparameters=False)
    model = skill_model_of(
        skill, stats, name="reaching", version=1, demo_ids=[d.demo_id for d in demos], request=request
    )
    store = HERE / "store"
    shutil.rmtree(store, ignore_errors=True)
    repository = SkillRepository(store)
    for demo in demos:
        repository.add_demo(demo)
    repository.add_model(model)
    via = ViaPoint(t=0.5, position=skill.prior.gmm.means[0, 1:].tolist(), covariance=(1e-6 * np.eye(3)).tolist())
    recovery = RecoveryRequest(skill="reaching", via_points=[via], n_points=10, method="mpgpr", request_id="r1")
    times, positions, covariances = recovery.via_arrays(dim=3)
    path = recovery_path_of(
        plan(skill, "mpgpr", np.linspace(0, skill.duration, 10), times, positions, covariances),
        skill="reaching",
        model_version=1,
        compute_time_ms=1.0,
        request_id="r1",
    )
    messages = {
        "Demonstration": demos[0],
        "DemoSummary": DemoSummary(skill="reaching", demo_id=demos[1].demo_id, n_samples=3, dim=3, duration=1.0),
        "StoreAck": StoreAck(kind="model", skill="reaching", version=1),
        "TrainRequest": request,
        "TrainReply": TrainReply(
            skill="reaching",
            version=1,
            demo_ids=model.demo_ids,
            n_components=2,
            kernels=model.kernels,
            time_range=model.time_range,
            train_time_s=0.5,
        ),
        "SkillModel": model,
        "ViaPoint": via,
        "RecoveryRequest": recovery,
        "RecoveryPath": path,
        "AnomalyEvent": AnomalyEvent(robot="arm0", skill="reaching", t=0.4, stamp_unix=1.0, position=[0.1, 0.2, 0.3]),
        "ErrorReply": ErrorReply(code="invalid_input", message="x", field="f", value="1"),
        "ModelIndex": ModelIndex(skill="reaching", versions=[1]),
    }
    assert set(messages) == set(ALL_MESSAGES)
    out = HERE / "messages"
    out.mkdir(exist_ok=True)
    for name, message in messages.items():
        if name != "SkillModel":  # the same bytes as the store's models/reaching/v000001.json
            (out / f"{name}.json").write_bytes(message.to_payload())
    print(json.dumps(sorted(p.name for p in out.iterdir())))


if __name__ == "__main__":
    main()
