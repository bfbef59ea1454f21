"""robocell services: thin Zenoh adapters from messages (schemas) to lfd calls.

skill_store (files in storage and mcap_files: MCAP demos, JSON models), learner, recovery; shared
pieces: zenoh_session (configs, router, key expressions), runtime (query answering, liveliness,
shutdown), client (RobocellClient), convert (messages <-> lfd objects), launcher (the embedded stack),
security (TLS, passwords, access control), recorder, importer. The errors
they raise are those of lfd.errors and schemas.errors.
"""
