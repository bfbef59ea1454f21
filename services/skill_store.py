"""Skill store service: a thin Zenoh adapter over services.storage.SkillRepository.

Demonstrations (``robocell/<cell>/demos/<skill>/<demo_id>``):
  get with a Demonstration payload -> StoreAck once durable (the acknowledged path);
  put of a Demonstration           -> stored, nothing to answer (the streaming path);
  get of a concrete key            -> the Demonstration;
  get of ``demos/<skill>/*``       -> one DemoSummary per demo (the full Demonstration with ``?full``).
Models (``robocell/<cell>/skills/<skill>/model``):
  get with a SkillModel payload -> StoreAck once durable; put of a SkillModel -> stored;
  get -> the latest SkillModel, ``?version=N`` that version, ``?versions`` a ModelIndex.
"""
from __future__ import annotations

from pathlib import Path

import zenoh

from lfd.errors import InputError
from schemas import Demonstration, ModelIndex, SkillModel
from schemas.limits import MAX_VERSION
from services.errors import NotFoundError
from services.runtime import Replies, Service, query_payload
from services.storage import SkillRepository
from services.zenoh_session import DEFAULT_CELL, check_key_matches


def _is_wild(key: str) -> bool:
    return "*" in key or "$" in key


class SkillStoreService(Service):
    name = "skill_store"

    def __init__(self, session: zenoh.Session, data_dir: str | Path, cell: str = DEFAULT_CELL):
        super().__init__(session, cell)
        self.repository = SkillRepository(data_dir)

    def declare(self) -> None:
        self.queryable(self.keys.all_demos, self._on_demo_query)
        self.subscriber(self.keys.all_demos, self._on_demo_put)
        self.queryable(self.keys.model("*"), self._on_model_query)
        self.subscriber(self.keys.model("*"), self._on_model_put)

    # -- demonstrations -------------------------------------------------------------------------
    def _ingest_demo(self, key: str, payload: bytes) -> Demonstration:
        skill, demo_id = self.keys.parse_demo(key)
        demo = Demonstration.from_payload(payload)
        check_key_matches(skill, demo_id, demo.skill, demo.demo_id, "demonstration")
        return demo

    def _on_demo_put(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            raise InputError("stored demonstrations cannot be deleted", field="key", value=str(sample.key_expr))
        demo = self._ingest_demo(str(sample.key_expr), sample.payload.to_bytes())
        self.repository.add_demo(demo)

    def _on_demo_query(self, query: zenoh.Query) -> Replies:
        key = str(query.key_expr)
        payload = query_payload(query)
        if payload is not None:
            if _is_wild(key):
                raise InputError("a demonstration must be sent on its concrete key demos/<skill>/<demo_id>",
                                 field="key", value=key)
            demo = self._ingest_demo(key, payload)
            return [(key, self.repository.add_demo(demo))]
        if not _is_wild(key):
            skill, demo_id = self.keys.parse_demo(key)
            return [(key, self.repository.demo(skill, demo_id))]
        return self._list_demos(query, key)

    def _list_demos(self, query: zenoh.Query, key: str) -> Replies:
        wanted = zenoh.KeyExpr(key)
        full = query.parameters.get("full") is not None
        replies = []
        for skill in self.repository.skills():
            for summary in self.repository.demo_summaries(skill):
                demo_key = self.keys.demo(skill, summary.demo_id)
                if wanted.intersects(zenoh.KeyExpr(demo_key)):
                    replies.append((demo_key, self.repository.demo(skill, summary.demo_id) if full else summary))
        return replies

    # -- models -------------------------------------------------------------------------------
    def _on_model_put(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            raise InputError("stored models cannot be deleted", field="key", value=str(sample.key_expr))
        skill = self.keys.parse_model(str(sample.key_expr))
        model = SkillModel.from_payload(sample.payload.to_bytes())
        check_key_matches(skill, None, model.skill, None, "model")
        self.repository.add_model(model)

    def _on_model_query(self, query: zenoh.Query) -> Replies:
        key = str(query.key_expr)
        payload = query_payload(query)
        if payload is not None:
            skill = self.keys.parse_model(key)
            model = SkillModel.from_payload(payload)
            check_key_matches(skill, None, model.skill, None, "model")
            return [(key, self.repository.add_model(model))]
        if _is_wild(key):
            wanted = zenoh.KeyExpr(key)
            return [(self.keys.model(skill), self.repository.model(skill))
                    for skill in self.repository.skills()
                    if self.repository.model_versions(skill) and wanted.intersects(zenoh.KeyExpr(self.keys.model(skill)))]
        skill = self.keys.parse_model(key)
        if query.parameters.get("versions") is not None:
            versions = self.repository.model_versions(skill)
            if not versions:
                raise NotFoundError(f"unknown skill {skill!r}: the store has no trained model for it",
                                    field="skill", value=skill)
            return [(key, ModelIndex(skill=skill, versions=versions))]
        return [(key, self.repository.model(skill, parse_version(query.parameters.get("version"))))]


def parse_version(text: str | None) -> int | None:
    """The ``version=N`` selector parameter as an int >= 1 (None when absent)."""
    if text is None:
        return None
    if not text.isdigit() or len(text) > 9 or not 1 <= int(text) <= MAX_VERSION:
        raise InputError(f"version must be a positive integer, got {text!r}", field="version", value=text)
    return int(text)

