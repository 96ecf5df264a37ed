"""Who may do what in a study: roles per study, held in the study file, and the check every operation makes.

Roles (schema 5; the member list is in the file, each change a ``member`` audit event):

=============  =====================================================================
``owner``      everything below, and changes who may do what (:func:`set_member`)
``designer``   reads the study and adopts a re-planned schedule or method for later rounds
``coordinator`` reads the study, proposes rounds, records and replaces decision logs
``viewer``     reads the study: its status, rounds, charts, audit trail and export
=============  =====================================================================

**Who is checked.** A *signed-in* person (:class:`.identity.Person` from the dashboard's OpenID
Connect sign-in) must be a member with a role that allows the action; everyone else is refused
with a message naming the study's owners. A *local* person - the command line, or the dashboard
in local single-user mode - acts with the authority of whoever can open the file: on one's own
computer the file system is the access control, and the roles would be a lock whose key lies
beside it. The local person is still named in every event, and the command line manages the
member list (``bots study members``) - how an operator gives a study from before schema 5 its
first owner.

A study without members (one migrated from schema 4 or earlier) is *open*: local people may do
everything, signed-in people nothing, until someone is made its owner.
"""

from __future__ import annotations

from pathlib import Path

from .identity import Person, current_person
from .store import REMOVED, ROLES, StoreError, StudyStore

ACTIONS = {
    "read": ("owner", "designer", "coordinator", "viewer"),
    "propose": ("owner", "coordinator"),
    "record": ("owner", "coordinator"),
    "replace": ("owner", "coordinator"),
    "adopt": ("owner", "designer"),
    "members": ("owner",),
    "migrate": ("owner",),
}
WHAT = {"read": "read this study", "propose": "propose a round", "record": "record a decision log",
        "replace": "replace a recorded log", "adopt": "adopt a re-planned schedule or method",
        "members": "change who may do what", "migrate": "upgrade the study file"}


def role_of(store: StudyStore, person: Person | None = None) -> str | None:
    """``person``'s role in the study (None: not a member). Matched by the person's id, else by its verified e-mail."""
    person = person or current_person()
    members = store.members()
    for key in person.keys():
        if key in members:
            return members[key][1]
    return None


def allowed(store: StudyStore, action: str, person: Person | None = None) -> bool:
    """Whether ``person`` (default: the one acting now) may do ``action`` (a key of :data:`ACTIONS`) in the study."""
    person = person or current_person()
    if not person.signed_in:
        return True
    if not store.integrity.ok:  # the member list is part of what the chain vouches for
        return False
    role = role_of(store, person)
    return role is not None and role in ACTIONS[action]


def owners(store: StudyStore) -> list[str]:
    return [name for name, role in store.members().values() if role == "owner"]


def require(store: StudyStore, action: str, person: Person | None = None) -> None:
    """:class:`StoreError` unless ``person`` may do ``action``; the message says who can let them."""
    person = person or current_person()
    if allowed(store, action, person):
        return
    if not store.integrity.ok:
        raise StoreError(f"{store.path.name}: the study's audit trail does not verify, so its member list cannot be "
                         "trusted and no one signed in may use it; the operator runs `bots study verify` and restores "
                         "the file from a backup")
    role = role_of(store, person)
    who = ", ".join(owners(store)) or "none yet"
    if role is None:
        if not store.members():
            raise StoreError(f"{store.path.name}: this study has no members yet (it is from before studies had roles): "
                             f"no one signed in may {WHAT[action]} until the operator makes someone its owner with "
                             f"`bots study members --db {store.path.name} --add PERSON --role owner`")
        raise StoreError(f"{store.path.name}: {person.name} is not a member of this study, so may not {WHAT[action]}; "
                         f"its owner(s) ({who}) can add you")
    need = " or ".join(ACTIONS[action])
    raise StoreError(f"{store.path.name}: as {role} {person.name} may not {WHAT[action]} (that needs the role {need}); "
                     f"its owner(s) ({who}) can change your role")


def members(db_path: str | Path) -> list[dict]:
    """The study's members now: ``person, name, role`` each (read access needed)."""
    with StudyStore.open(db_path, readonly=True) as store:
        require(store, "read")
        return store.member_rows()


def set_member(db_path: str | Path, person: str, role: str, name: str | None = None) -> list[dict]:
    """Give ``person`` (an id as sign-in names it, ``email:ADDRESS``, or a local name) ``role`` (or ``"removed"``).

    Needs the role ``owner`` (or a local person). Returns the members afterwards.
    """
    key = str(person).strip()
    if key.lower().startswith("email:"):
        key = "email:" + key[6:].strip().lower()
    if role not in (*ROLES, REMOVED):
        raise StoreError(f"role {role!r}: must be one of {', '.join(ROLES)} (or {REMOVED!r} to remove someone)")
    with StudyStore.open(db_path) as store:
        require(store, "members")
        store.set_member(key, role, name)
        return store.member_rows()


def role_in(path: str | Path, person: Person) -> str | None:
    """``person``'s role in the study file ``path`` (``"local"`` for a local person; None: not a member, or a file
    that cannot be opened or whose audit trail does not verify)."""
    if not person.signed_in:
        return "local"
    try:
        with StudyStore.open(path, readonly=True) as store:
            return role_of(store, person) if store.integrity.ok else None
    except StoreError:
        return None


def studies_of(folder: str | Path, person: Person) -> list[tuple[Path, str]]:
    """The study files directly in ``folder`` that ``person`` may read, with the role: ``(path, role)`` sorted by name.

    A local person sees every study file (role ``"local"``); a file that cannot be opened is left out.
    """
    out = []
    for path in sorted(Path(folder).glob("*.db")):
        if path.is_symlink() or not path.is_file():
            continue
        role = role_in(path, person)
        if role is not None:
            out.append((path, role))
    return out
