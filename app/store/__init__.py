"""Persistence for the planning service: engines and sessions (db), ORM models, the content-addressed file
store (files), the append-only audit log (audit), and the services the API and CLI share (accounts, subjects,
results). Knows nothing of HTTP."""
