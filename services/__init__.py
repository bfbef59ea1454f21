"""robocell services: thin Zenoh adapters from messages (schemas) to lfd calls.

skill_store (storage: MCAP demos, JSON models), learner, recovery; shared pieces: zenoh_session
(configs, router, key expressions), runtime (query answering, liveliness, shutdown), client
(RobocellClient), launcher (the embedded stack), recorder, importer, convert.
"""
