"""Users and bearer tokens. Tokens are random and only their HMAC-SHA256 digest is stored."""
from __future__ import annotations

import hashlib
import hmac
import secrets

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from iters.store.models import User

LOCAL_USER = "local"


def hash_token(token: str, secret: str | None = None) -> str:
    """Hex digest of a token: HMAC-SHA256 with the server secret, or plain SHA-256 without one."""
    if secret:
        return hmac.new(secret.encode(), token.encode(), hashlib.sha256).hexdigest()
    return hashlib.sha256(token.encode()).hexdigest()


def create_user(session: Session, name: str, secret: str | None = None) -> tuple[User, str]:
    """Create a user with a fresh token; returns the user and the token (shown once, never stored)."""
    token = "it_" + secrets.token_urlsafe(32)
    user = User(name=name, token_hash=hash_token(token, secret), is_local=False)
    session.add(user)
    session.flush()
    return user, token


def rotate_token(session: Session, user: User, secret: str | None = None) -> str:
    """Give ``user`` a new token (the old one stops working)."""
    token = "it_" + secrets.token_urlsafe(32)
    user.token_hash = hash_token(token, secret)
    session.flush()
    return token


def user_by_token(session: Session, token: str, secret: str | None = None) -> User | None:
    """The user owning ``token``, or None."""
    digest = hash_token(token, secret)
    return session.scalars(select(User).where(User.token_hash == digest)).first()


def ensure_local_user(session: Session) -> User:
    """The default user of local single-user mode (created on first use)."""
    user = session.scalars(select(User).where(User.name == LOCAL_USER)).first()
    if user is not None:
        return user
    try:
        with session.begin_nested():
            user = User(name=LOCAL_USER, token_hash=None, is_local=True)
            session.add(user)
    except IntegrityError:  # created concurrently by another process
        user = session.scalars(select(User).where(User.name == LOCAL_USER)).one()
    return user
