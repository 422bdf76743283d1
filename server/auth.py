"""API tokens and roles: ``viewer`` reads, ``operator`` also submits, aborts and resets, ``admin`` all;
browser sessions, signed in with a token, for reading."""

from __future__ import annotations

import difflib
import hashlib
import hmac
import secrets
import threading
import time
from dataclasses import dataclass
from enum import IntEnum


class Role(IntEnum):
    viewer = 1
    operator = 2
    admin = 3


@dataclass(frozen=True)
class Token:
    role: str
    secret: str
    name: str = ""

    @property
    def who(self) -> str:
        """The name recorded on jobs and events: the token's name, or its role and a fingerprint."""
        return self.name or f"{self.role}-{hashlib.sha256(self.secret.encode()).hexdigest()[:6]}"


@dataclass(frozen=True)
class Principal:
    role: Role
    who: str


ANONYMOUS = Principal(Role.viewer, "anonymous")


MIN_SECRET_LENGTH = 8


def parse_tokens(text: str, source: str = "SCRAPELAB_API_TOKENS") -> list[Token]:
    """``role:token`` or ``role:token:name`` entries, separated by commas or newlines; ``#`` comments.

    .. warning:: An error names the entry by its position in ``source`` and never quotes it: any
       part of an entry may be a secret (a token pasted without its role, or role and token swapped).
    """
    tokens = []
    lines = text.splitlines()
    position = 0
    for line_number, line in enumerate(lines, 1):
        for raw in line.split(","):  # a comment runs to the next comma or line
            entry = raw.split("#", 1)[0].strip()
            if not entry:
                continue
            position += 1
            where = f"{source} entry {position}" + (f" (line {line_number})" if len(lines) > 1 else "")
            role, sep, rest = entry.partition(":")
            secret, _, name = rest.partition(":")
            if not sep:
                raise ValueError(f"{where} has no ':': expected role:token (or role:token:name), role first")
            if role not in Role.__members__:
                raise ValueError(f"{where}: {_describe_role(role)}")
            if len(secret) < MIN_SECRET_LENGTH:
                raise ValueError(
                    f"{where}: the {role}'s token is shorter than {MIN_SECRET_LENGTH} characters: use a longer secret"
                )
            tokens.append(Token(role=role, secret=secret, name=name.strip()))
    return tokens


def _describe_role(role: str) -> str:
    """What is wrong with a role, quoting it only when it is a short misspelling of a real one."""
    known = "viewer, operator or admin"
    close = difflib.get_close_matches(role.lower(), list(Role.__members__), n=1, cutoff=0.6)
    if not close or len(role) > 12:  # nothing like a role: perhaps a secret, not to be echoed
        return f"the role (before the first ':') is not {known}"
    return f"role {role!r} is not {known} (did you mean {close[0]!r}?)"


def authenticate(tokens: list[Token], secret: str) -> Principal | None:
    for token in tokens:
        if hmac.compare_digest(token.secret.encode(), secret.encode()):
            return Principal(Role[token.role], token.who)
    return None


class BrowserSessions:
    """Sign-ins of browsers, for what a browser cannot send a header with (``EventSource``, links).

    A session is a random id in an HttpOnly cookie (``server/api/routes/session.py``), kept here,
    never the token itself. It grants reading only: its principal is a viewer, whatever the token's
    role, and ``get_principal`` reads it on GET requests alone, so a forged cross-site request can
    change nothing. Kept in memory: a restart signs browsers out, and the dashboard signs in again
    with the token it holds.
    """

    def __init__(self, ttl_s: float, max_sessions: int = 10_000) -> None:
        self.ttl_s = ttl_s
        self.max_sessions = max_sessions
        # sha256 of the id -> (who, expiry on the monotonic clock): the store holds no usable cookie.
        self._sessions: dict[bytes, tuple[str, float]] = {}
        self._lock = threading.Lock()

    def open(self, principal: Principal) -> str:
        session_id = secrets.token_urlsafe(32)
        now = time.monotonic()
        with self._lock:
            if len(self._sessions) >= self.max_sessions:
                self._sessions = {key: value for key, value in self._sessions.items() if value[1] > now}
                while len(self._sessions) >= self.max_sessions:  # oldest first (insertion order)
                    del self._sessions[next(iter(self._sessions))]
            self._sessions[_digest(session_id)] = (principal.who, now + self.ttl_s)
        return session_id

    def principal(self, session_id: str) -> Principal | None:
        """The reader this session signs in, or None if it is unknown or has expired."""
        key = _digest(session_id)
        with self._lock:
            entry = self._sessions.get(key)
            if entry is None:
                return None
            if entry[1] <= time.monotonic():
                del self._sessions[key]
                return None
        return Principal(Role.viewer, entry[0])

    def close(self, session_id: str) -> None:
        with self._lock:
            self._sessions.pop(_digest(session_id), None)


def _digest(session_id: str) -> bytes:
    return hashlib.sha256(session_id.encode()).digest()
