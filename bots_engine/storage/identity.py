"""Who is acting: the person a study's audit events are by and whose role a study checks.

A :class:`Person` is either **signed in** - the dashboard behind OpenID Connect sign-in, where the
provider vouches for the issuer and subject - or **local**: the command line (``bots study``) and
the dashboard in local single-user mode, where the operating-system user (or ``--as NAME`` /
``$BOTS_ACTOR``) is the name and the file system decides who may open a study file at all.

The person in effect is set for a block of code with :func:`acting_as` (a context variable, so
threads and the dashboard's worker processes each carry their own) and read with
:func:`current_person`; :func:`run_as` is the picklable form the dashboard sends to a worker.
No streamlit import: the dashboard builds the person from ``st.user`` and passes it down.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

ACTOR_ENV = "BOTS_ACTOR"  # who the events this process writes are by, when no person is set (`--as NAME` sets one)
MAX_ACTOR = 200


def actor_problem(name: str) -> str | None:
    """Why ``name`` cannot name who made an event (None: it can): one line of plain text, at most 200 characters."""
    text = name.strip()
    if not text or len(text) > MAX_ACTOR or any(ord(ch) < 32 for ch in text):
        return f"who made a change is one line of plain text of 1 to {MAX_ACTOR} characters, got {name[:60]!r}"
    return None


def _line(text: str, limit: int) -> str:
    """``text`` as one line of plain text of at most ``limit`` characters."""
    flat = " ".join("".join(ch if ord(ch) >= 32 else " " for ch in str(text)).split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


@dataclass(frozen=True)
class Person:
    """Someone who acts on a study.

    ``id``: the stable key a study's member list holds - ``SUBJECT at ISSUER`` for a signed-in person
    (the OpenID ``sub`` claim at its ``iss``), the name for a local one. ``name``: how people read
    it. ``email``: the provider's (verified) e-mail address, by which an owner may add someone who
    has not signed in yet (``email:ADDRESS``). ``signed_in``: whether an identity provider vouches for it.
    """

    id: str
    name: str
    email: str | None = None
    signed_in: bool = False

    @classmethod
    def local(cls, name: str | None = None) -> Person:
        """The local person: ``name``, else ``$BOTS_ACTOR``, else the operating-system user and host."""
        chosen = name if name is not None and actor_problem(name) is None else None
        env = os.environ.get(ACTOR_ENV, "")
        if chosen is None and env and actor_problem(env) is None:
            chosen = env
        text = chosen.strip() if chosen is not None else _os_user()
        return cls(id=text, name=text)

    @classmethod
    def from_claims(cls, claims: dict[str, Any]) -> Person:
        """A signed-in person from an OpenID Connect ID token's claims (``iss``, ``sub``; ``name``, ``email``).

        ValueError naming the claim when ``iss`` or ``sub`` is missing: without them no one can be told apart.
        """
        iss, sub = str(claims.get("iss") or "").strip(), str(claims.get("sub") or "").strip()
        if not iss or not sub:
            raise ValueError("the identity provider's token has no " + ("'iss'" if not iss else "'sub'") +
                             " claim: sign-in cannot tell people apart without the issuer and the subject")
        email = str(claims.get("email") or "").strip().lower() or None
        if email is not None and claims.get("email_verified") is False:  # an address the provider did not check
            email = None
        name = _line(str(claims.get("name") or claims.get("preferred_username") or email or sub), 80)
        return cls(id=_line(f"{sub} at {iss}", 160), name=name, email=email, signed_in=True)

    @property
    def actor(self) -> str:
        """How an audit event names this person: the name, and for a signed-in person the subject and issuer."""
        if self.signed_in:
            return _line(f"{self.name} [{self.id}]", MAX_ACTOR)
        return _line(self.name, MAX_ACTOR)

    def keys(self) -> tuple[str, ...]:
        """The member-list keys that mean this person: the id, and ``email:ADDRESS`` for a verified address."""
        return (self.id, f"email:{self.email}") if self.email else (self.id,)


def _os_user() -> str:
    import getpass
    import socket

    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = f"uid {os.getuid()}" if hasattr(os, "getuid") else "unknown"
    return f"os user {user} on {socket.gethostname()}"


_PERSON: contextvars.ContextVar[Person | None] = contextvars.ContextVar("bots_person", default=None)


def current_person() -> Person:
    """The person acting now: the one :func:`acting_as` set, else :meth:`Person.local`."""
    return _PERSON.get() or Person.local()


def current_actor() -> str:
    """Who audit events written now are by (:attr:`Person.actor` of :func:`current_person`)."""
    return current_person().actor


@contextlib.contextmanager
def acting_as(person: Person | None) -> Iterator[Person]:
    """Within the block, :func:`current_person` is ``person`` (None: the local person)."""
    token = _PERSON.set(person)
    try:
        yield current_person()
    finally:
        _PERSON.reset(token)


def run_as(person: Person | None, fn: Callable, *args, **kwargs):
    """``fn(*args, **kwargs)`` acting as ``person`` (picklable: the dashboard sends it to a worker process)."""
    with acting_as(person):
        return fn(*args, **kwargs)
