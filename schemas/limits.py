"""Every size bound robocell enforces, in one place.

Each message and stored record is checked against these before anything acts on it; a payload that
breaks one gets an ErrorReply naming the bound (codes ``too_large``, ``invalid_input``,
``limit_exceeded``). :func:`limits_table` gives the rows of the Limits table in docs/protocol.md; change the
numbers here only.
"""

from __future__ import annotations

import re

#: Message schema version carried by every message and stored record.
SCHEMA_VERSION = 2
#: Versions still read (records and messages written by earlier builds); what they lack takes its default.
READABLE_SCHEMA_VERSIONS = (1, 2)

#: Largest payload (bytes) any queryable or subscriber parses. Checked before JSON decoding.
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024
#: Largest Zenoh message (bytes) a session or router reassembles (rx max_message_size): payload bound + 1 MiB.
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + 1024 * 1024
#: Largest request payload (bytes) for small requests (TrainRequest, RecoveryRequest, queries).
MAX_REQUEST_BYTES = 1024 * 1024

#: Samples (time steps) in one demonstration.
MAX_SAMPLES_PER_DEMO = 20_000
#: Demonstrations stored per skill; the store refuses further ones.
MAX_DEMOS_PER_SKILL = 10_000
#: Demonstrations one training uses (the most recent ones when the skill has more).
MAX_TRAIN_DEMOS = 50
#: Output dimension D of positions and via-points.
MAX_DIM = 16
#: Via-points in one RecoveryRequest.
MAX_VIA_POINTS = 64
#: Query times in one RecoveryRequest (and points in a RecoveryPath).
MAX_QUERY_POINTS = 2_000
#: Largest magnitude of a time (s) in a demonstration, via-point or query time: unix stamps fit, and
#: times in nanoseconds (MCAP log times) and squared times stay finite.
MAX_ABS_TIME_S = 1e10
#: Longest demonstration (s): last sample time minus first.
MAX_DEMO_DURATION_S = 86_400.0
#: Largest magnitude of a position coordinate (m, or rad for joints) in a demonstration, via-point or
#: anomaly; a via-point covariance entry is bounded by its square. Sums of squares over a training set stay finite.
MAX_ABS_POSITION = 1e6
#: GMM components of a skill.
MAX_COMPONENTS = 32
#: Largest model version number (versions count up from 1).
MAX_VERSION = 999_999_999
#: Contact points in one AnomalyEvent.
MAX_CONTACT_POINTS = 256
#: Entries in a free-form metadata mapping.
MAX_METADATA_ENTRIES = 64
#: Characters of a free-form text field (source, message, metadata value).
MAX_TEXT_CHARS = 2_000
#: Nesting depth of the lfd skill parameters embedded in a SkillModel.
MAX_NESTING_DEPTH = 8

#: Worker threads of each queryable's queue (requests run there, never on Zenoh's threads).
QUERY_LANE_WORKERS = 2
#: Requests one queryable holds waiting or running, all requesters together; beyond: `busy`.
QUERY_LANE_PENDING = 256
#: Requests one queryable holds waiting or running for one requester; beyond: `busy`.
QUERY_LANE_PER_REQUESTER = 4
#: Heavy requests (full demonstration listings) waiting or running, all requesters, on one worker.
HEAVY_LANE_PENDING = 4
#: Heavy requests waiting or running for one requester.
HEAVY_LANE_PER_REQUESTER = 1
#: Trainings the learner holds waiting or running (one runs at a time).
TRAIN_LANE_PENDING = 4
#: Trainings the learner holds waiting or running for one requester.
TRAIN_LANE_PER_REQUESTER = 1
#: Requests per second one requester may start on one queryable (token bucket refill); beyond: `busy`.
# Twice what a client waiting for each answer sends at 1 ms per answer, so that one never meets it.
QUERY_RATE_PER_S = 2000.0
#: Requests one requester may start at once on one queryable after being idle (token bucket size).
QUERY_BURST = 200
#: Tokens a query refused as `busy` still costs its requester (down to minus the burst): asking on gets less.
# A requester refused more than QUERY_RATE_PER_S / 4 = 500 times a second loses tokens (a flood keeping
# thousands of queries outstanding is refused thousands of times); a client retrying `busy` (at most 200 a
# second, services.client.BUSY_BACKOFF_S) gains them.
REFUSED_REQUEST_COST = 4.0
#: Put samples the store holds waiting or being written (one worker, never Zenoh's threads); beyond: dropped.
# A put is unacknowledged: what must be stored goes through the acknowledged ingest keys. A dropped sample is
# logged (services.runtime.DropLog).
SAMPLE_LANE_PENDING = 256
#: Bytes of put samples the store holds waiting or being written; beyond: dropped.
SAMPLE_LANE_BYTES = 64 * 1024 * 1024
#: Put samples per second the store starts writing, all publishers together; beyond: dropped.
SAMPLE_RATE_PER_S = 500.0
#: Put samples the store starts writing at once after being idle.
SAMPLE_BURST = 256
#: Heavy requests (full demonstration listings) per second one requester may start.
HEAVY_RATE_PER_S = 2.0
#: Heavy requests one requester may start at once after being idle.
HEAVY_BURST = 4
#: Trainings per second one requester may start.
TRAIN_RATE_PER_S = 0.5
#: Trainings one requester may start at once after being idle.
TRAIN_BURST = 4
#: Bytes of a request's attachment (requester and deadline) a service reads; a longer one counts as `anonymous`.
MAX_ATTACHMENT_BYTES = 1024
#: Requesters per second a queue starts to tell apart; beyond, a new name shares the `anonymous` one.
NEW_REQUESTERS_PER_S = 20.0
#: Requesters a queue tells apart at once (the longest idle are forgotten first).
MAX_TRACKED_REQUESTERS = 1024
#: Largest training grid x output dimension (n_points x D): the size of the matrices training and KMP factorise.
MAX_TRAIN_GRID_X_DIM = 600
#: Largest training work: alignment grid points x demonstrations x output dimension.
MAX_TRAIN_WORK = 30_000

#: Skill names, demo ids, robot names and service names: safe as a Zenoh key chunk and a file name.
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"


def is_name(text: str) -> bool:
    """Whether ``text`` is a name by NAME_PATTERN (what the messages' Name fields accept)."""
    return re.fullmatch(NAME_PATTERN, text) is not None


def limits_table() -> list[tuple[str, object, str]]:
    """The limits as (name, value, description) rows, for the Limits table of docs/protocol.md."""
    import inspect
    import sys

    source = inspect.getsource(sys.modules[__name__])
    rows, comment = [], ""
    for line in source.splitlines():
        if line.startswith("#: "):
            comment = line[3:]
        elif comment and " = " in line and line.split(" = ")[0].isupper():
            name = line.split(" = ")[0]
            rows.append((name, globals()[name], comment))
            comment = ""
    return rows
