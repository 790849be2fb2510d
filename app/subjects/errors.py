"""The importer's one error type: what is wrong with an import, naming the option or landmark to fix."""

from __future__ import annotations


class SubjectImportError(ValueError):
    """A subject cannot be imported as given; `field` names the option (mandible, landmarks, name, …)."""

    def __init__(self, message: str, *, field: str):
        super().__init__(message)
        self.field = field


class MeshImportError(SubjectImportError):
    """A bone mesh file is unusable (unreadable, truncated, empty, open, absurd size…)."""


class LandmarkError(SubjectImportError):
    """A landmark file is unreadable, or its points are missing, duplicated or off their bone."""

    def __init__(self, message: str, *, field: str = "landmarks"):
        super().__init__(message, field=field)
