"""Roles per study (schema 5): the member list in the file, the engine's refusals, each change an audit event."""

from __future__ import annotations

import sqlite3

import pytest
from conftest import TINY
from storage_testing import as_schema_4, bots

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.config import StudyConfig
from bots_engine.storage.access import allowed, members, role_of, set_member, studies_of
from bots_engine.storage.identity import Person, acting_as, current_person
from bots_engine.storage.store import StoreError, StudyStore

ISSUER = "https://idp.example.org/realms/trial"
ADA = Person.from_claims({"iss": ISSUER, "sub": "u-ada", "name": "Ada Lovelace", "email": "Ada@Example.org"})
BOB = Person.from_claims({"iss": ISSUER, "sub": "u-bob", "name": "Bob Hill", "email": "bob@example.org"})


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "s.db"
    with acting_as(ADA):  # made in the dashboard by a signed-in person: she owns it
        storage.create_study(StudyConfig.from_dict(TINY), path)
    return path


def test_a_signed_in_person_is_told_apart_by_issuer_and_subject():
    assert ADA.id == f"u-ada at {ISSUER}" and ADA.signed_in and ADA.email == "ada@example.org"
    assert ADA.actor == f"Ada Lovelace [u-ada at {ISSUER}]"
    assert ADA.keys() == (ADA.id, "email:ada@example.org")
    unverified = Person.from_claims({"iss": ISSUER, "sub": "x", "email": "ada@example.org", "email_verified": False})
    assert unverified.email is None and unverified.keys() == (unverified.id,)  # an unchecked address matches nothing
    with pytest.raises(ValueError, match="'sub'"):
        Person.from_claims({"iss": ISSUER, "name": "No One"})
    assert not current_person().signed_in  # outside sign-in: the local person (operating-system user)


def test_the_creator_owns_the_study_and_others_are_refused(db, tmp_path):
    with acting_as(ADA):
        assert members(db) == [{"person": ADA.id, "name": "Ada Lovelace", "role": "owner"}]
        events = storage.status(db)["events"]
    assert [(e["kind"], e["actor"]) for e in events] == [("create", ADA.actor), ("member", ADA.actor)]
    with acting_as(BOB), pytest.raises(StoreError, match=r"Bob Hill is not a member of this study.*Ada Lovelace"):
        storage.status(db)
    with acting_as(BOB), pytest.raises(StoreError, match="not a member"):
        storage.next_round(db, tmp_path / "r0")


def test_roles_allow_what_they_name_and_the_engine_refuses_the_rest(db, tmp_path):
    with acting_as(ADA):
        set_member(db, BOB.id, "viewer", "Bob Hill")
    with acting_as(BOB):
        assert storage.status(db)["rounds_recorded"] == 0  # a viewer reads
        with pytest.raises(StoreError, match=r"as viewer Bob Hill may not propose a round \(that needs the role owner "
                                             r"or coordinator\)"):
            storage.next_round(db, tmp_path / "r0")
        with pytest.raises(StoreError, match="may not change who may do what"):
            set_member(db, BOB.id, "owner")
    before = db.read_bytes()
    with acting_as(ADA):
        set_member(db, BOB.id, "coordinator")
    assert db.read_bytes() != before
    with acting_as(BOB):
        files = storage.next_round(db, tmp_path / "r0")
        assert storage.simulate_round(db).status == "recorded"
        with StudyStore.open(db, readonly=True) as store:
            assert role_of(store) == "coordinator" and not allowed(store, "adopt") and not allowed(store, "members")
    events = storage.status(db)["events"]  # the local operator reads every study
    assert [e["kind"] for e in events] == ["create", "member", "member", "member", "propose", "record"]
    assert events[-2]["actor"] == BOB.actor and events[-1]["actor"] == BOB.actor and files.round_index == 0
    assert [e["message"] for e in events[2:4]] == [f"Bob Hill ({BOB.id}) is now viewer",
                                                   f"Bob Hill ({BOB.id}) is now coordinator"]


def test_an_owner_adds_someone_by_a_verified_email_before_they_ever_signed_in(db, tmp_path):
    with acting_as(ADA):
        rows = set_member(db, "email:Bob@Example.org", "coordinator")
    assert {"person": "email:bob@example.org", "name": "email:bob@example.org", "role": "coordinator"} in rows
    with acting_as(BOB):
        storage.next_round(db, tmp_path / "r0")
    impostor = Person.from_claims({"iss": ISSUER, "sub": "u-eve", "name": "Eve", "email": "bob@example.org",
                                   "email_verified": False})
    with acting_as(impostor), pytest.raises(StoreError, match="not a member"):
        storage.status(db)


def test_the_last_owner_stays_and_a_bad_role_or_person_is_refused(db):
    with acting_as(ADA):
        with pytest.raises(StoreError, match="only owner"):
            set_member(db, ADA.id, "viewer")
        with pytest.raises(StoreError, match="must be one of owner, designer, coordinator, viewer"):
            set_member(db, BOB.id, "admin")
        with pytest.raises(StoreError, match="one line of plain text"):
            set_member(db, "line\nbreak", "viewer")
        with pytest.raises(StoreError, match="not a member"):
            set_member(db, BOB.id, "removed")
        set_member(db, BOB.id, "owner")
        set_member(db, ADA.id, "removed")  # another owner exists now
    with acting_as(ADA), pytest.raises(StoreError, match="not a member"):
        storage.status(db)


def test_a_role_given_behind_the_stores_back_counts_for_nothing_and_breaks_verify(db, tmp_path):
    with sqlite3.connect(db) as c:  # Bob makes himself owner without an event
        c.execute("INSERT INTO members (person, name, role, set_by, created) VALUES (?, 'Bob', 'owner', 'x', 'now')",
                  (BOB.id,))
    with acting_as(BOB), pytest.raises(StoreError):
        storage.next_round(db, tmp_path / "r0")
    report = storage.verify(db)
    assert not report["ok"] and "written by no event" in report["summary"]


def test_an_edited_role_breaks_the_chain(db):
    with acting_as(ADA):
        set_member(db, BOB.id, "viewer")
    with sqlite3.connect(db) as c:
        c.execute("UPDATE members SET role = 'owner' WHERE person = ?", (BOB.id,))
    report = storage.verify(db)
    assert not report["ok"] and "content no longer hashes" in report["summary"]
    with acting_as(BOB), pytest.raises(StoreError, match="does not verify, so its member list cannot be trusted"):
        storage.status(db)  # the edited role is never honoured


def test_a_schema_4_study_migrates_open_and_the_operator_gives_it_an_owner(tmp_path):
    db = tmp_path / "old.db"
    storage.create_study(StudyConfig.from_dict(TINY), db)
    as_schema_4(db)
    assert storage.migrate(db)["to"] == 5
    assert members(db) == []  # open: the local operator may act, no one signed in may
    storage.next_round(db, tmp_path / "r0")
    with acting_as(ADA), pytest.raises(StoreError, match="no members yet.*bots study members --db old.db --add"):
        storage.status(db)
    assert studies_of(tmp_path, ADA) == []
    assert main(["study", "members", "--db", str(db), "--add", ADA.id, "--role", "owner", "--name", "Ada"]) == 0
    with acting_as(ADA):
        assert storage.status(db)["rounds_recorded"] == 0
    assert studies_of(tmp_path, ADA) == [(db, "owner")]
    assert studies_of(tmp_path, BOB) == []
    assert [p for p, _ in studies_of(tmp_path, Person.local())] == [db]


def test_the_members_command(tmp_path, capsys):
    db = tmp_path / "s.db"
    storage.create_study(StudyConfig.from_dict(TINY), db)
    assert main(["study", "members", "--db", str(db), "--add", "email:sam@site.org", "--role", "viewer",
                 "--as", "Dr Ada"]) == 0
    out = capsys.readouterr().out
    assert "email:sam@site.org is now viewer" in out and "audit head:" in out
    assert main(["study", "members", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "owner" in out and "viewer       email:sam@site.org" in out
    assert storage.status(db)["events"][-1]["actor"] == "Dr Ada"
    assert main(["study", "members", "--db", str(db), "--remove", "email:sam@site.org"]) == 0
    assert "removed" in capsys.readouterr().out
    assert main(["study", "members", "--db", str(db), "--add", "x"]) == 2
    assert "say which role with --role" in capsys.readouterr().err
    r = bots("study", "members", "--db", str(db), "--add", "x", "--role", "admin")
    assert r.returncode == 2 and "invalid choice: 'admin'" in r.stderr and "Traceback" not in r.stderr
