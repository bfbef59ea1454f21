"""Skill store service: a thin Zenoh adapter over services.storage.SkillRepository.

Writes and reads have keys of their own, so that the router's access control (which sees keys and
message kinds, never payloads) can let a service read what it may not write.

Demonstrations:
  put of a Demonstration on ``demos/<skill>/<demo_id>``           -> stored (the streaming path);
  get with a Demonstration payload on ``ingest/demos/<skill>/<demo_id>``
                                                                  -> StoreAck once durable (acknowledged);
  get of ``demos/<skill>/<demo_id>``                              -> the Demonstration;
  get of ``demos/<skill>/*``                                      -> one DemoSummary per demo (the full
                                                                     Demonstration with ``?full``).
Models:
  put of a SkillModel on ``skills/<skill>/model``                 -> stored (the learner's announcement);
  get with a SkillModel payload on ``ingest/models/<skill>``      -> StoreAck once durable (acknowledged);
  get of ``skills/<skill>/model``                                 -> the latest SkillModel, ``?version=N``
                                                                     that version, ``?versions`` a ModelIndex;
  get of ``skills/*/model``                                       -> each skill's latest SkillModel (no version
                                                                     selector: versions are per skill).
A get with a payload on a read key, or without one on an ingest key, gets an ErrorReply (field ``payload``).
All keys are under ``robocell/<cell>/`` (services.zenoh_session.Keys).
"""

from __future__ import annotations

from pathlib import Path

import zenoh

from robocell.lfd.errors import InputError
from robocell.schemas import Demonstration, ModelIndex, SkillModel
from robocell.schemas.errors import NotFoundError
from robocell.schemas.limits import MAX_VERSION
from robocell.services.convert import skill_of
from robocell.services.runtime import SAMPLE_LANE, Replies, Service, query_payload
from robocell.services.storage import SkillRepository, locked_data_dir
from robocell.services.zenoh_session import DEFAULT_CELL, check_key_matches, is_wild


def read_only(query: zenoh.Query, write_key: str) -> None:
    """Raise InputError if a read query carries a payload (writes go to ``write_key``)."""
    if query.payload is not None:
        raise InputError(
            f"{query.key_expr} is read-only and a get there carries no payload; send an "
            f"acknowledged write to {write_key}",
            field="payload",
            value=str(query.key_expr),
        )


def write_payload(query: zenoh.Query, what: str) -> bytes:
    """The payload of an acknowledged write; InputError if there is none."""
    payload = query_payload(query)
    if payload is None:
        raise InputError(
            f"an acknowledged write to {query.key_expr} needs a {what} payload", field="payload", value=None
        )
    return payload


class SkillStoreService(Service):
    name = "skill_store"

    def __init__(self, session: zenoh.Session, data_dir: str | Path, cell: str = DEFAULT_CELL):
        super().__init__(session, cell)
        self._lock_file = locked_data_dir(Path(data_dir))  # before the rebuild, which may move files
        try:
            self.repository = SkillRepository(data_dir)
        except BaseException:
            self._lock_file.close()
            raise

    def close(self) -> None:
        super().close()
        self._lock_file.close()

    def declare(self) -> None:
        self.queryable(self.keys.all_demos, self._on_demo_query, heavy=is_full_listing)
        self.subscriber(self.keys.all_demos, self._on_demo_put, SAMPLE_LANE)  # a durable write each
        self.queryable(self.keys.demo_ingest(), self._on_demo_ingest)
        self.queryable(self.keys.model(), self._on_model_query)
        self.subscriber(self.keys.model(), self._on_model_put, SAMPLE_LANE)
        self.queryable(self.keys.model_ingest(), self._on_model_ingest)
        self.queryable(self.keys.skills, self._on_skills_query)

    # -- demonstrations -------------------------------------------------------------------------
    @staticmethod
    def _demo_of(skill: str, demo_id: str, payload: bytes) -> Demonstration:
        demo = Demonstration.from_payload(payload)
        check_key_matches(skill, demo_id, demo.skill, demo.demo_id, "demonstration")
        return demo

    def _on_demo_put(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            raise InputError("stored demonstrations cannot be deleted", field="key", value=str(sample.key_expr))
        skill, demo_id = self.keys.parse_demo(str(sample.key_expr))
        self.repository.add_demo(self._demo_of(skill, demo_id, sample.payload.to_bytes()))

    def _on_demo_ingest(self, query: zenoh.Query) -> Replies:
        key = str(query.key_expr)
        skill, demo_id = self.keys.parse_demo_ingest(key)
        demo = self._demo_of(skill, demo_id, write_payload(query, "Demonstration"))
        return [(key, self.repository.add_demo(demo))]

    def _on_demo_query(self, query: zenoh.Query) -> Replies:
        key = str(query.key_expr)
        read_only(query, self.keys.demo_ingest("<skill>", "<demo_id>"))
        if not is_wild(key):
            skill, demo_id = self.keys.parse_demo(key)
            return [(key, self.repository.demo(skill, demo_id))]
        return self._list_demos(query, key)

    def _list_demos(self, query: zenoh.Query, key: str) -> Replies:
        """One reply per matching demonstration, each read when it is sent (a full listing holds one
        demonstration in memory at a time, not all of them)."""
        wanted = zenoh.KeyExpr(key)
        full = query.parameters.get("full") is not None
        for skill in self.repository.skills():
            for summary in self.repository.demo_summaries(skill):
                demo_key = self.keys.demo(skill, summary.demo_id)
                if wanted.intersects(zenoh.KeyExpr(demo_key)):
                    yield demo_key, (self.repository.demo_reply(skill, summary.demo_id) if full else summary)

    # -- models -------------------------------------------------------------------------------
    @staticmethod
    def _model_of(skill: str, payload: bytes) -> SkillModel:
        model = SkillModel.from_payload(payload)
        check_key_matches(skill, None, model.skill, None, "model")
        skill_of(model)  # its parameters build the skill, or no recovery service could ever plan with it
        return model

    def _on_model_put(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            raise InputError("stored models cannot be deleted", field="key", value=str(sample.key_expr))
        skill = self.keys.parse_model(str(sample.key_expr))
        self.repository.add_model(self._model_of(skill, sample.payload.to_bytes()))

    def _on_model_ingest(self, query: zenoh.Query) -> Replies:
        key = str(query.key_expr)
        skill = self.keys.parse_model_ingest(key)
        model = self._model_of(skill, write_payload(query, "SkillModel"))
        return [(key, self.repository.add_model(model))]

    def _on_model_query(self, query: zenoh.Query) -> Replies:
        key = str(query.key_expr)
        read_only(query, self.keys.model_ingest("<skill>"))
        # Zenoh's own parameters start with "_" (_anyke: replies on any key).
        unknown = sorted(name for name, _ in query.parameters if name not in MODEL_PARAMETERS and name[:1] != "_")
        if unknown:  # a misspelt ?verison=2 must not be answered with the latest version
            raise InputError(
                f"a model query takes the parameters {' or '.join(MODEL_PARAMETERS)}, got {', '.join(unknown)}",
                field="parameters",
                value=str(query.parameters),
            )
        if is_wild(key):
            asked = [name for name in MODEL_PARAMETERS if query.parameters.get(name) is not None]
            if asked:  # a version number is one skill's: the latest of every skill must not stand in for it
                raise InputError(
                    f"a wildcard model query answers each skill's latest model and takes no {asked[0]}; ask one "
                    f"skill's {self.keys.model('<skill>')}?version=N or ?versions, or {self.keys.skills} for "
                    "every skill's versions",
                    field="parameters",
                    value=str(query.parameters),
                )
            wanted = zenoh.KeyExpr(key)
            return [
                (self.keys.model(skill), self.repository.model(skill))
                for skill in self.repository.skills()
                if self.repository.model_versions(skill) and wanted.intersects(zenoh.KeyExpr(self.keys.model(skill)))
            ]
        skill = self.keys.parse_model(key)
        if query.parameters.get("versions") is not None:
            versions = self.repository.model_versions(skill)
            if not versions:
                raise NotFoundError(
                    f"unknown skill {skill!r}: the store has no trained model for it", field="skill", value=skill
                )
            return [(key, ModelIndex(skill=skill, versions=versions))]
        return [(key, self.repository.model(skill, parse_version(query.parameters.get("version"))))]

    def _on_skills_query(self, query: zenoh.Query) -> Replies:
        read_only(query, self.keys.demo_ingest("<skill>", "<demo_id>"))
        return [(self.keys.skills, self.repository.skill_index())]


#: The selector parameters of a model query: ``version=N`` (that version) or ``versions`` (the list of them).
MODEL_PARAMETERS = ("version", "versions")


def is_full_listing(query: zenoh.Query) -> bool:
    """A ``?full`` listing of demonstrations: heavy work, queued apart from the light reads."""
    return is_wild(str(query.key_expr)) and query.parameters.get("full") is not None


def parse_version(text: str | None) -> int | None:
    """The ``version=N`` selector parameter as an int >= 1 (None when absent)."""
    if text is None:
        return None
    if not (text.isascii() and text.isdigit()) or len(text) > 9 or not 1 <= int(text) <= MAX_VERSION:
        raise InputError(f"version must be a positive integer, got {text!r}", field="version", value=text)
    return int(text)
