"""The store's one exception family; the API maps each to its status code in one place (app/api/errors.py)."""

from __future__ import annotations


class StoreError(Exception):
    """A request the store cannot carry out; the message says why in words an admin or surgeon can act on."""

    def __init__(self, message: str, *, field: str | None = None):
        self.field = field
        super().__init__(message)


class NotFound(StoreError):
    """No such entity — or one the caller may not see (we never say which: 404 for both)."""


class Forbidden(StoreError):
    """The caller may see the entity but not do this to it (e.g. a viewer writing)."""


class Conflict(StoreError):
    """The entity's state does not allow this now (e.g. deleting a plan with results, a stale If-Match)."""


class InvalidInput(StoreError):
    """A value is malformed or out of range; `field` names it."""


class AuthError(StoreError):
    """Credentials missing, wrong, expired or revoked."""
