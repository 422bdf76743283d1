"""API tokens and roles: ``viewer`` reads, ``operator`` also submits, aborts and resets, ``admin`` all."""

from __future__ import annotations

import hashlib
import hmac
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


def parse_tokens(text: str) -> list[Token]:
    """``role:token`` or ``role:token:name`` entries, separated by commas or newlines; ``#`` comments."""
    tokens = []
    for raw in text.replace("\n", ",").split(","):
        entry = raw.split("#", 1)[0].strip()
        if not entry:
            continue
        role, sep, rest = entry.partition(":")
        secret, _, name = rest.partition(":")
        if not sep or role not in Role.__members__:
            raise ValueError(
                f"API token entry {entry[:12]!r}...: expected role:token with role viewer, operator or admin"
            )
        if len(secret) < 8:
            raise ValueError(f"API token for role {role!r} is shorter than 8 characters: use a longer secret")
        tokens.append(Token(role=role, secret=secret, name=name.strip()))
    return tokens


def authenticate(tokens: list[Token], secret: str) -> Principal | None:
    for token in tokens:
        if hmac.compare_digest(token.secret.encode(), secret.encode()):
            return Principal(Role[token.role], token.who)
    return None
