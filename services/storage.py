"""The skill store's files: demonstrations as MCAP, model versions as JSON, written durably.

Layout under the data directory::

    demos/<skill>/<demo_id>.mcap     one demonstration (services.mcap_files)
    models/<skill>/v000001.json      one validated SkillModel version
    quarantine/                      files found unreadable (at start or when read), a .reason.txt beside each

A write goes to a temporary file in the same directory, is fsynced, then hard-linked to its final name
(which fails if that name exists, so nothing is ever overwritten) and the directory is fsynced. Only
then is it acknowledged. At start the index is rebuilt from disk: a temporary file left by a crash is
recovered when complete (it was never acknowledged, but it is kept; it replaces a damaged final file)
and quarantined otherwise. Every read of a demonstration checks all of its MCAP CRCs.
"""

from __future__ import annotations

import io
import logging
import os
import re
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from robocell.lfd.errors import InputError
from robocell.schemas import Demonstration, DemoSummary, SkillIndex, SkillModel, SkillSummary, StoreAck
from robocell.schemas.base import Encoded
from robocell.schemas.errors import (
    ConflictError,
    CorruptRecordError,
    LimitExceededError,
    NotFoundError,
    ServiceUnavailableError,
)
from robocell.schemas.limits import MAX_DEMOS_PER_SKILL, SCHEMA_VERSION
from robocell.services.mcap_files import read_demo_mcap, read_demo_payload, write_demo_mcap

T = TypeVar("T")
#: How a payload of this build's schema version starts (Message.to_payload writes schema_version first).
CURRENT_PAYLOAD_START = b'{"schema_version":%d,' % SCHEMA_VERSION

log = logging.getLogger("robocell.store")

TEMP_SUFFIX = ".tmp"


def model_file_name(version: int) -> str:
    return f"v{version:06d}.json"


def unfinished_writes(root: str | Path) -> list[Path]:
    """Temporary files of writes not yet renamed into place under a store's data directory ``root``
    (none once a rebuild has recovered or quarantined them)."""
    return sorted(Path(root).glob(f"*/*/.*{TEMP_SUFFIX}"))


def fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_durably(path: Path, data: bytes) -> bool:
    """Write ``data`` to ``path`` atomically and durably, never replacing an existing file.

    Returns False (and writes nothing) when ``path`` already exists.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}{TEMP_SUFFIX}")
    with temp.open("wb") as stream:
        stream.write(data)
        stream.flush()
        os.fsync(stream.fileno())
    try:
        os.link(temp, path)  # atomic, and fails instead of overwriting
    except FileExistsError:
        return False
    finally:
        temp.unlink(missing_ok=True)
    fsync_directory(path.parent)
    return True


#: Joins the parts of a quarantined file's relative path: no skill, demo id or file name holds it.
QUARANTINE_SEPARATOR = "+"


def quarantine_name(quarantine_dir: Path, relative: Path) -> Path:
    """A free name in ``quarantine_dir`` for the file at ``relative`` (to the data directory).

    ``<stamp>+demos+<skill>+<file>``: the path's parts joined by a character that names never hold, so
    two files never map to one name (``a/b-c.mcap`` and ``a-b/c.mcap`` stay apart); a file quarantined
    twice within a second gets a ``.N`` suffix instead of replacing the first one.
    """
    stamp = time.strftime("%Y%m%dT%H%M%S")
    base = QUARANTINE_SEPARATOR.join((stamp, *relative.parts))
    target, n = quarantine_dir / base, 1
    while target.exists() or target.with_name(target.name + ".reason.txt").exists():
        target, n = quarantine_dir / f"{base}.{n}", n + 1
    return target


def quarantined_model_versions(quarantine_dir: Path) -> list[tuple[str, int]]:
    """(skill, version) of every model file in ``quarantine_dir`` (named by :func:`quarantine_name`): versions
    that stay taken after the store restarts."""
    found = []
    for path in quarantine_dir.glob(f"*{QUARANTINE_SEPARATOR}models{QUARANTINE_SEPARATOR}*"):
        parts = path.name.split(QUARANTINE_SEPARATOR)
        match = re.fullmatch(r"v(\d+)\.json(\.\d+)?", parts[-1]) if len(parts) == 4 else None
        if match:
            found.append((parts[2], int(match.group(1))))
    return found


def demo_bytes(demo: Demonstration) -> bytes:
    buffer = io.BytesIO()
    write_demo_mcap(buffer, demo)
    return buffer.getvalue()


def summarize(demo: Demonstration, stored_unix: float) -> DemoSummary:
    return DemoSummary(
        skill=demo.skill,
        demo_id=demo.demo_id,
        n_samples=len(demo.times),
        dim=demo.dim,
        duration=demo.times[-1] - demo.times[0],
        source=demo.source,
        stored_unix=stored_unix,
        has_orientations=demo.orientations is not None,
    )


@dataclass
class RebuildReport:
    """What the start-up scan found."""

    demos: int = 0
    models: int = 0
    recovered: list[Path] = field(default_factory=list)
    quarantined: list[Path] = field(default_factory=list)
    seconds: float = 0.0


def _request_id_of(model: SkillModel) -> str | None:
    return None if model.train_request is None else model.train_request.request_id


#: The file under a data directory that one skill store at a time holds an exclusive lock on.
LOCK_NAME = ".lock"
#: How long a store waits for that lock (s) before refusing to start: the time a store whose launcher died
#: takes to notice and close.
LOCK_WAIT_S = 3.0


def locked_data_dir(root: Path):
    """An open file holding the exclusive lock on the data directory ``root`` (made when missing), released
    when the file is closed or the process dies: two stores writing one directory would each index only the
    files it saw at its start, and answer differently.

    Raises
    ------
    ServiceUnavailableError naming ``data_dir`` when another process still holds the lock after LOCK_WAIT_S,
    or the directory cannot be made or written.
    """
    import fcntl

    try:
        root.mkdir(parents=True, exist_ok=True)
        handle = (root / LOCK_NAME).open("a+")
    except OSError as exc:
        raise ServiceUnavailableError(
            f"cannot use {str(root)!r} as the store's data directory: {exc.strerror}", field="data_dir", value=str(root)
        ) from None
    deadline = time.monotonic() + LOCK_WAIT_S  # a store that outlived its launcher may still be closing
    while True:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return handle
        except BlockingIOError:
            if time.monotonic() >= deadline:
                break
            time.sleep(0.1)
    handle.close()
    raise ServiceUnavailableError(
        f"another skill store serves {str(root)!r} (it holds {LOCK_NAME} there); stop it, or give this one "
        "another --data-dir",
        field="data_dir",
        value=str(root),
    )


class SkillRepository:
    """Demonstrations and model versions on disk, with an in-memory index. Thread-safe."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.demo_dir = self.root / "demos"
        self.model_dir = self.root / "models"
        self.quarantine_dir = self.root / "quarantine"
        self._lock = threading.RLock()
        self._demos: dict[str, dict[str, DemoSummary]] = {}
        #: The dimensions each skill's demonstrations have (one, but for stores older than the check; a
        #: dimension whose demos were quarantined since stays, which only lets more in).
        self._dims: dict[str, set[int]] = {}
        self._models: dict[str, dict[int, Path]] = {}
        self._latest: dict[str, SkillModel] = {}
        #: The highest model version each skill has had, quarantined ones included: a version number is
        #: never given to two models.
        self._highest: dict[str, int] = {}
        #: (skill, TrainRequest.request_id) -> the version trained for that request.
        self._trained: dict[tuple[str, str], int] = {}
        self.report = self.rebuild()

    # -- start-up ---------------------------------------------------------------------------------
    def rebuild(self) -> RebuildReport:
        """Rebuild the index from disk, recovering or quarantining what a crash left behind."""
        started = time.perf_counter()
        report = RebuildReport()
        with self._lock:
            self._demos.clear()
            self._dims.clear()
            self._models.clear()
            self._latest.clear()
            self._highest.clear()
            self._trained.clear()
            for directory in (self.demo_dir, self.model_dir):
                directory.mkdir(parents=True, exist_ok=True)
            for temp in unfinished_writes(self.root):
                self._recover_temp(temp, report)
            for path in sorted(self.demo_dir.glob("*/*.mcap")):
                self._index_demo_file(path, report)
            for path in sorted(self.model_dir.glob("*/*.json")):
                self._index_model_file(path, report)
            for skill, version in quarantined_model_versions(self.quarantine_dir):
                self._highest[skill] = max(self._highest.get(skill, 0), version)
        report.demos = sum(len(d) for d in self._demos.values())
        report.models = sum(len(m) for m in self._models.values())
        report.seconds = time.perf_counter() - started
        if report.recovered or report.quarantined:
            log.warning(
                "store rebuild: recovered %d, quarantined %d file(s) in %s",
                len(report.recovered),
                len(report.quarantined),
                self.quarantine_dir,
            )
        return report

    def _read_any(self, path: Path) -> Demonstration | SkillModel:
        if path.parent.parent == self.demo_dir:
            return read_demo_mcap(path)
        return SkillModel.from_payload(path.read_bytes())

    def _recover_temp(self, temp: Path, report: RebuildReport) -> None:
        final = temp.with_name(temp.name[1:].rsplit(".", 2)[0])  # .NAME.<id>.tmp -> NAME
        try:
            record = self._read_any(temp)
            self._check_name(final, record)
        except InputError as exc:
            self._quarantine(temp, f"incomplete write left by a crash: {exc.message}", report)
            return
        stored = None
        if final.exists():
            try:
                stored = self._read_any(final)
            except InputError as exc:  # the final file is damaged: the complete temp file replaces it
                self._quarantine(final, f"unreadable, replaced by the complete {temp.name}: {exc.message}", report)
        if stored is None:
            os.replace(temp, final)
            fsync_directory(final.parent)
            report.recovered.append(final)
            log.warning("recovered %s from an unfinished write", final)
        elif stored == record:
            temp.unlink()  # crash between link and unlink: the data is in the final file
        else:
            self._quarantine(temp, f"differs from the stored {final.name}", report)

    def _check_name(self, path: Path, record: Demonstration | SkillModel) -> None:
        if isinstance(record, Demonstration):
            expected = (path.parent.name, path.stem)
            found = (record.skill, record.demo_id)
        else:
            expected = (path.parent.name, path.name)
            found = (record.skill, model_file_name(record.version))
        if expected != found:
            raise InputError(f"{path.name} holds {found}, its path says {expected}", field="file", value=str(path))

    def _index_demo_file(self, path: Path, report: RebuildReport) -> None:
        try:
            demo = read_demo_mcap(path)
            self._check_name(path, demo)
        except InputError as exc:
            self._quarantine(path, exc.message, report)
            return
        self._remember_demo(demo, path.stat().st_mtime)

    def _remember_demo(self, demo: Demonstration, stored_unix: float) -> None:
        self._demos.setdefault(demo.skill, {})[demo.demo_id] = summarize(demo, stored_unix)
        self._dims.setdefault(demo.skill, set()).add(demo.dim)

    def _index_model_file(self, path: Path, report: RebuildReport) -> None:
        try:
            model = SkillModel.from_payload(path.read_bytes())
            self._check_name(path, model)
        except (InputError, OSError) as exc:
            self._quarantine(path, getattr(exc, "message", str(exc)), report)
            return
        self._remember_model(model, path)

    def _quarantine(self, path: Path, reason: str, report: RebuildReport | None = None) -> Path:
        """Move ``path`` into the quarantine directory under a name no other file gets, with its reason beside it."""
        with self._lock:
            self.quarantine_dir.mkdir(parents=True, exist_ok=True)
            target = quarantine_name(self.quarantine_dir, path.relative_to(self.root))
            os.replace(path, target)
            target.with_name(target.name + ".reason.txt").write_text(f"{path}\n{reason}\n")
            fsync_directory(self.quarantine_dir)
        if report is not None:
            report.quarantined.append(target)
        log.warning("quarantined %s: %s", path, reason)
        return target

    # -- demonstrations -----------------------------------------------------------------------------
    def demo_path(self, skill: str, demo_id: str) -> Path:
        return self.demo_dir / skill / f"{demo_id}.mcap"

    def add_demo(self, demo: Demonstration) -> StoreAck:
        """Store a demonstration durably. Re-sending identical content is acknowledged as a duplicate.

        Raises
        ------
        ConflictError
            A different demonstration is stored under the same skill and demo id.
        LimitExceededError
            The skill already holds MAX_DEMOS_PER_SKILL demonstrations.
        """
        with self._lock:
            known = self._demos.get(demo.skill, {})
            if demo.demo_id in known:
                return self._duplicate_demo(demo)
            dims = self._dims.get(demo.skill, set())
            # No training could use both: refused, not stored. (A store older than this check may hold several
            # dimensions for one skill: a demo of any of them is still taken.)
            if dims and demo.dim not in dims:
                raise ConflictError(
                    f"skill {demo.skill!r} holds {'/'.join(map(str, sorted(dims)))}-D demonstrations; "
                    f"{demo.demo_id} is {demo.dim}-D: store it under another skill",
                    field="positions",
                    value=demo.dim,
                )
            if len(known) >= MAX_DEMOS_PER_SKILL:
                raise LimitExceededError(
                    f"skill {demo.skill!r} already holds {len(known)} demonstrations (limit {MAX_DEMOS_PER_SKILL})",
                    field="skill",
                    value=demo.skill,
                )
            path = self.demo_path(demo.skill, demo.demo_id)
            if not write_durably(path, demo_bytes(demo)):
                return self._duplicate_demo(demo)
            self._remember_demo(demo, time.time())
        return StoreAck(kind="demo", skill=demo.skill, demo_id=demo.demo_id)

    def _duplicate_demo(self, demo: Demonstration) -> StoreAck:
        if self.demo(demo.skill, demo.demo_id) != demo:
            raise ConflictError(
                f"demonstration {demo.skill}/{demo.demo_id} is already stored with different "
                "content; stored demonstrations are never overwritten",
                field="demo_id",
                value=demo.demo_id,
            )
        return StoreAck(kind="demo", skill=demo.skill, demo_id=demo.demo_id, duplicate=True)

    def demo(self, skill: str, demo_id: str) -> Demonstration:
        """A stored demonstration; raises NotFoundError."""
        return self._read_demo(skill, demo_id, read_demo_mcap)

    def demo_reply(self, skill: str, demo_id: str) -> Demonstration | Encoded:
        """A stored demonstration to send: the stored payload as it is (its file's CRCs checked) when it
        has this build's schema version, so that a full listing costs no parse and no serialisation of
        every sample (a 10,000 x 16 demonstration is 3 MB of JSON); else the parsed message (an older
        record, sent with what it lacks at its defaults)."""
        payload = self._read_demo(skill, demo_id, read_demo_payload)
        if payload.startswith(CURRENT_PAYLOAD_START):
            return Encoded(Demonstration, payload)
        return self._read_demo(skill, demo_id, read_demo_mcap)

    def _read_demo(self, skill: str, demo_id: str, read: Callable[[Path], T]) -> T:
        """``read`` of a stored demonstration's file; raises NotFoundError, and CorruptRecordError after
        quarantining a file that fails its check."""
        if demo_id not in self._demos.get(skill, {}):
            self._require_skill(skill, self._demos, "demonstrations")
            raise NotFoundError(f"skill {skill!r} has no demonstration {demo_id!r}", field="demo_id", value=demo_id)
        path = self.demo_path(skill, demo_id)
        try:
            return read(path)
        except InputError as exc:
            with self._lock:
                if self._demos.get(skill, {}).pop(demo_id, None) is not None:
                    self._quarantine(path, f"failed its check when read: {exc.message}")
            raise CorruptRecordError(
                f"demonstration {skill}/{demo_id} is damaged on disk ({exc.message}); the store quarantined it",
                field="demo_id",
                value=demo_id,
            ) from None

    def demo_summaries(self, skill: str) -> list[DemoSummary]:
        """Summaries of a skill's demonstrations in storage order (oldest first); [] for an unknown skill."""
        with self._lock:
            return sorted(self._demos.get(skill, {}).values(), key=lambda s: (s.stored_unix, s.demo_id))

    def skills(self) -> list[str]:
        """Skills with at least one demonstration or model."""
        with self._lock:
            return sorted(set(self._demos) | set(self._models))

    def skill_index(self) -> SkillIndex:
        """Every skill with its demonstration count and model versions."""
        with self._lock:
            entries = []
            for skill in sorted(set(self._demos) | set(self._models)):
                versions = sorted(self._models.get(skill, {}))
                entries.append(
                    SkillSummary(
                        skill=skill,
                        demos=len(self._demos.get(skill, {})),
                        versions=versions,
                        latest_version=versions[-1] if versions else None,
                    )
                )
        return SkillIndex(skills=entries)

    def _require_skill(self, skill: str, table: dict, what: str) -> None:
        if skill not in table:
            raise NotFoundError(f"unknown skill {skill!r}: the store has no {what} for it", field="skill", value=skill)

    # -- models -----------------------------------------------------------------------------------
    def _remember_model(self, model: SkillModel, path: Path) -> None:
        self._models.setdefault(model.skill, {})[model.version] = path
        request_id = _request_id_of(model)
        if request_id is not None:
            self._trained.setdefault((model.skill, request_id), model.version)
        latest = self._latest.get(model.skill)
        if latest is None or model.version > latest.version:
            self._latest[model.skill] = model
        self._highest[model.skill] = max(self._highest.get(model.skill, 0), model.version)

    def next_model_version(self, skill: str) -> int:
        """The version the next model of ``skill`` must carry: one more than the newest it has had (1 at first;
        a version quarantined since stays taken)."""
        with self._lock:
            return self._highest.get(skill, 0) + 1

    def add_model(self, model: SkillModel) -> StoreAck:
        """Store a model version durably; identical re-sends are duplicates, different ones conflicts.

        The store assigns versions: a new model must carry :meth:`next_model_version`, anything else
        is a conflict (field ``version``), so versions count up by one and nobody can jump ahead. A
        request is trained into one version only: a model whose TrainRequest's ``request_id`` already
        has a stored version is not stored; the ack names that version (``duplicate``), so every
        learner that trained the request (or a retry of it) answers with the same version.
        """
        with self._lock:
            request_id = _request_id_of(model)
            trained = self._trained.get((model.skill, request_id)) if request_id is not None else None
            if trained is not None:
                return StoreAck(kind="model", skill=model.skill, version=trained, duplicate=True)
            known = model.version in self._models.get(model.skill, {})
            expected = self.next_model_version(model.skill)
            if not known and model.version != expected:
                raise ConflictError(
                    f"model {model.skill} version {model.version} is not the store's next version {expected}",
                    field="version",
                    value=model.version,
                )
            path = self.model_dir / model.skill / model_file_name(model.version)
            if known or not write_durably(path, model.to_payload()):
                if self.model(model.skill, model.version) != model:
                    raise ConflictError(
                        f"model {model.skill} version {model.version} is already stored with different content",
                        field="version",
                        value=model.version,
                    )
                return StoreAck(kind="model", skill=model.skill, version=model.version, duplicate=True)
            self._remember_model(model, path)
        return StoreAck(kind="model", skill=model.skill, version=model.version)

    def model(self, skill: str, version: int | None = None) -> SkillModel:
        """The latest (or the given) model version of a skill; raises NotFoundError."""
        with self._lock:
            self._require_skill(skill, self._models, "trained model")
            if version is None:
                if skill in self._latest:
                    return self._latest[skill]
                if not self._models[skill]:  # every version quarantined
                    raise NotFoundError(
                        f"skill {skill!r} has no readable model left: the store quarantined every version",
                        field="skill",
                        value=skill,
                    )
                version = max(self._models[skill])  # the latest was quarantined: the newest left, read below
                newest = True
            else:
                newest = False
            path = self._models[skill].get(version)
            if path is None:
                raise NotFoundError(
                    f"skill {skill!r} has no model version {version} (it has {sorted(self._models[skill])})",
                    field="version",
                    value=version,
                )
        try:
            model = SkillModel.from_payload(path.read_bytes())
        except (InputError, OSError) as exc:
            with self._lock:
                if self._models.get(skill, {}).pop(version, None) is not None:
                    self._quarantine(path, f"failed its check when read: {getattr(exc, 'message', exc)}")
                if getattr(self._latest.get(skill), "version", None) == version:  # latest is the newest readable
                    del self._latest[skill]
            raise CorruptRecordError(
                f"model {skill} version {version} is damaged on disk; the store quarantined it",
                field="version",
                value=version,
            ) from None
        if newest:
            with self._lock:
                self._latest.setdefault(skill, model)
        return model

    def model_versions(self, skill: str) -> list[int]:
        with self._lock:
            return sorted(self._models.get(skill, {}))
