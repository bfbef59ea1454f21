"""Ask a robocell cell for a recovery path with nothing but `zenoh` and `json` (no robocell import).

    python docs/examples/plain_zenoh_recover.py [ENDPOINT] [SKILL]

ENDPOINT defaults to tcp/127.0.0.1:7447 (where `robocell up` listens), SKILL to reaching (the skill of
the tour in the README, trained by `robocell train reaching`). Prints the planned path's first and last
mean positions; exits 1 with the service's ErrorReply when it refuses the request.
"""

import json
import sys

import zenoh

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
skill = sys.argv[2] if len(sys.argv) > 2 else "reaching"

config = zenoh.Config()
config.insert_json5("mode", '"client"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")

# A RecoveryRequest (schemas/json/RecoveryRequest.json): times in seconds on the skill's aligned time
# axis, positions in metres; a via-point without "covariance" gets 1e-6 m^2 on the diagonal.
request = {
    "schema_version": 2,
    "skill": skill,
    "via_points": [{"t": 2.0, "position": [0.62, 0.05, 0.25]}],
    "n_points": 50,
    "method": "mpgpr",
}

with zenoh.open(config) as session:
    replies = session.get("robocell/cell1/recovery/plan", payload=json.dumps(request), timeout=10.0)
    for reply in replies:
        if reply.ok is None:  # an ErrorReply (code, message, field, value), or "Timeout" from zenoh
            print("error reply:", reply.err.payload.to_string(), file=sys.stderr)
            sys.exit(1)
        path = json.loads(reply.ok.payload.to_string())  # a RecoveryPath
        print(f"model v{path['model_version']}, {len(path['times'])} points, plan {path['compute_time_ms']:.2f} ms")
        print("start", [round(v, 3) for v in path["mean"][0]], "end", [round(v, 3) for v in path["mean"][-1]])
        sys.exit(0)
print("no reply: is the recovery service running?", file=sys.stderr)
sys.exit(2)
