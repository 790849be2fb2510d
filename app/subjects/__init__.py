"""Importing a patient's jaw: CT/MRI-derived bone meshes and landmarks → a validated Subject, stored with its
meshes, and queued for its envelope and baseline brain.

mesh_io.py reads and checks meshes, landmarks.py reads landmark files and lists the names, transfer.py fills
missing landmarks from the reference subject, importer.py builds and checks the subject (no database),
service.py stores it (all or nothing), lists, shows readiness, exports and deletes. The admin CLI
(`posselt subject …`) and the REST upload call the same functions.
"""
