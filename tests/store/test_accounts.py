"""Accounts: argon2id passwords, tokens shown once and stored hashed, scoped, revocable and expiring;
roles; every write in the audit log."""

from __future__ import annotations

from datetime import timedelta

import pytest
from sqlalchemy import select

from app.store import accounts
from app.store.db import session_scope
from app.store.errors import AuthError, Conflict, Forbidden, InvalidInput
from app.store.models import ApiToken, AuditEntry, User, utcnow
from tests.store.fixtures import BOOTSTRAP, PASSWORD, add_user


def test_a_password_is_stored_as_an_argon2id_hash_and_checked_against_it(engine):
    add_user(engine, "alice")
    with session_scope(engine) as session:
        user = session.scalar(select(User).where(User.username == "alice"))
        assert user.password_hash.startswith("$argon2id$")
        assert PASSWORD not in user.password_hash
        assert accounts.authenticate(session, "alice", PASSWORD).id == user.id
        assert accounts.authenticate(session, "alice", PASSWORD + "!") is None
        assert accounts.authenticate(session, "nobody", PASSWORD) is None


def test_a_deactivated_user_can_neither_log_in_nor_use_their_tokens(engine):
    user_id, _, token = add_user(engine, "bob")
    with session_scope(engine) as session:
        accounts.update_user(session, BOOTSTRAP, user_id, is_active=False)
    with session_scope(engine) as session:
        assert accounts.authenticate(session, "bob", PASSWORD) is None
        with pytest.raises(AuthError, match="deactivated"):
            accounts.actor_for_token(session, token)


def test_a_token_is_shown_once_and_only_its_sha256_is_stored(engine):
    _, _, token = add_user(engine, "carol")
    with session_scope(engine) as session:
        row = session.scalar(select(ApiToken))
        assert row.token_hash == accounts.sha256_hex(token) and token not in (row.token_hash, row.prefix)
        assert token.startswith(row.prefix) and len(row.prefix) < 16
        assert accounts.actor_for_token(session, token).username == "carol"


def test_an_expired_or_revoked_token_is_refused(engine):
    user_id, _, token = add_user(engine, "dave")
    with session_scope(engine) as session:
        row = session.scalar(select(ApiToken).where(ApiToken.user_id == user_id))
        row.expires_at = utcnow() - timedelta(seconds=1)
    with session_scope(engine) as session, pytest.raises(AuthError, match="expired"):
        accounts.actor_for_token(session, token)
    with session_scope(engine) as session:
        user = session.get(User, user_id)
        token2 = accounts.create_token(session, BOOTSTRAP, user)[1]
        token2_id = session.scalar(select(ApiToken.id).where(ApiToken.token_hash == accounts.sha256_hex(token2)))
        accounts.revoke_token(session, BOOTSTRAP, token2_id)
    with session_scope(engine) as session, pytest.raises(AuthError, match="revoked"):
        accounts.actor_for_token(session, token2)


def test_a_token_cannot_hold_scopes_its_users_role_does_not_allow(engine):
    user_id, _, _ = add_user(engine, "erin", role="viewer")
    with session_scope(engine) as session:
        user = session.get(User, user_id)
        with pytest.raises(InvalidInput, match="scopes"):
            accounts.create_token(session, BOOTSTRAP, user, scopes=["read", "write"])
        _, token = accounts.create_token(session, BOOTSTRAP, user, scopes=["read"])
        actor = accounts.actor_for_token(session, token)
        assert actor.scopes == {"read"} and not actor.can_write


def test_a_read_only_token_of_a_surgeon_cannot_write(engine):
    user_id, _, _ = add_user(engine, "frank", role="surgeon")
    with session_scope(engine) as session:
        _, token = accounts.create_token(session, BOOTSTRAP, session.get(User, user_id), scopes=["read"])
        actor = accounts.actor_for_token(session, token)
        assert actor.role == "surgeon" and not actor.can_write


def test_only_admins_manage_users_and_nobody_can_take_away_their_own_admin_role(engine):
    _, surgeon, _ = add_user(engine, "gina", role="surgeon")
    admin_id, admin, _ = add_user(engine, "hank", role="admin")
    with session_scope(engine) as session:
        with pytest.raises(Forbidden):
            accounts.add_user(session, surgeon, "ivan", "admin", "Team A", PASSWORD)
        with pytest.raises(Conflict):
            accounts.update_user(session, admin, admin_id, role="viewer")
        with pytest.raises(InvalidInput, match="password"):
            accounts.add_user(session, admin, "judy", "viewer", "Team A", "short")


def test_every_account_write_is_in_the_audit_log_with_hashes_of_before_and_after(engine):
    user_id, _, _ = add_user(engine, "kate")
    with session_scope(engine) as session:
        accounts.update_user(session, BOOTSTRAP, user_id, role="viewer")
    with session_scope(engine) as session:
        entries = session.scalars(select(AuditEntry).order_by(AuditEntry.id)).all()
        actions = [e.action for e in entries]
        assert actions == ["team.create", "user.create", "token.create", "user.update"]
        update = entries[-1]
        assert update.entity_id == str(user_id) and update.actor == "test-bootstrap (cli)"
        assert update.before_hash and update.after_hash and update.before_hash != update.after_hash
        assert update.before_hash == entries[1].after_hash  # the same user state as just after creation
