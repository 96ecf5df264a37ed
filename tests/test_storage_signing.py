"""Signed head logs: the deployment's Ed25519 key signs every line, and verify accepts only signed lines."""

from __future__ import annotations

import os
import stat

import pytest
from test_storage_audit import _rewrite_whole_chain

from bots_engine import storage
from bots_engine.cli import main
from bots_engine.storage.signing import generate_key, load_private, sign


@pytest.fixture
def keys(tmp_path):
    return generate_key(tmp_path / "deployment")


def test_keygen_writes_a_private_key_only_its_owner_reads_and_never_overwrites(tmp_path, capsys):
    assert main(["study", "keygen", "--out", str(tmp_path / "audit")]) == 0
    assert "BOTS_AUDIT_SIGNING_KEY=" in capsys.readouterr().out
    assert stat.S_IMODE(os.stat(tmp_path / "audit.key").st_mode) == 0o600
    assert main(["study", "keygen", "--out", str(tmp_path / "audit")]) == 2
    assert "never overwritten" in capsys.readouterr().err


def test_a_signed_log_verifies_and_a_forged_or_edited_line_does_not(study_copy, tmp_path, monkeypatch, capsys, keys):
    private, public = keys
    log = tmp_path / "heads.log"
    monkeypatch.setenv("BOTS_AUDIT_HEAD_LOG", str(log))
    monkeypatch.setenv("BOTS_AUDIT_SIGNING_KEY", str(private))
    assert main(["study", "next", "--db", str(study_copy), "--out", str(tmp_path / "r2")]) == 0
    assert main(["study", "simulate-round", "--db", str(study_copy)]) == 0
    lines = log.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 2 and all(len(line.split("\t")) == 4 for line in lines)
    capsys.readouterr()
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log), "--public-key", str(public)]) == 0
    assert "extends the anchor" in capsys.readouterr().out

    # the attacker rewrites the study file consistently and appends its new head, unsigned (they lack the key)
    _rewrite_whole_chain(study_copy)
    forged_head = storage.status(study_copy)["head"]
    with open(log, "a", encoding="utf-8") as fh:
        fh.write(f"2027-01-01T00:00:00Z\t{study_copy.resolve()}\t{forged_head}\n")
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log)]) == 0  # unsigned check: fooled
    capsys.readouterr()
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log), "--public-key", str(public)]) == 2
    err = capsys.readouterr().err
    assert "line 3" in err and "is not signed: the head log was edited" in err
    # ... or signs it with a key of their own
    other, _ = generate_key(tmp_path / "other")
    lines = log.read_text(encoding="utf-8").splitlines()[:2]
    t = "2027-01-01T00:00:00Z"
    forged = sign(load_private(other), t, str(study_copy.resolve()), forged_head)
    lines.append(f"{t}\t{study_copy.resolve()}\t{forged_head}\t{forged}")
    log.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log), "--public-key", str(public)]) == 2
    assert "not signed by this key" in capsys.readouterr().err
    # without the forged line, the last signed head exposes the rewrite
    log.write_text("\n".join(lines[:2]) + "\n", encoding="utf-8")
    assert main(["study", "verify", "--db", str(study_copy), "--against", str(log), "--public-key", str(public)]) == 1
    assert "rewritten since the anchor" in capsys.readouterr().out


def test_a_key_that_cannot_be_used_refuses_the_write_before_it_starts(study_copy, tmp_path, monkeypatch, capsys):
    log = tmp_path / "heads.log"
    bad = tmp_path / "bad.key"
    bad.write_text("not a key", encoding="utf-8")
    monkeypatch.setenv("BOTS_AUDIT_HEAD_LOG", str(log))
    monkeypatch.setenv("BOTS_AUDIT_SIGNING_KEY", str(bad))
    before = study_copy.read_bytes()
    assert main(["study", "next", "--db", str(study_copy), "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err
    assert "BOTS_AUDIT_SIGNING_KEY" in err and "nothing was written" in err and "Traceback" not in err
    assert study_copy.read_bytes() == before and not log.exists()
    assert main(["study", "verify", "--db", str(study_copy), "--public-key", str(bad)]) == 2
    assert "--public-key goes with --against" in capsys.readouterr().err
