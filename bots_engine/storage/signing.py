"""Signed audit heads: each line of the head log signed with the deployment's Ed25519 key (``cryptography``).

The head log (``$BOTS_AUDIT_HEAD_LOG``) keeps every head a study file has had; someone who can
write both the study file and the log could still rewrite both consistently. With
``$BOTS_AUDIT_SIGNING_KEY`` naming a private key that only the deployment holds (not in the
studies folder, readable by the server's user only), every line gets a fourth field, the
signature of ``time<TAB>file<TAB>head``; ``bots study verify --against LOG --public-key PUB``
then accepts only lines the key signed, so a forged or edited line - and with it a rewritten
study file - is found by anyone holding the public key.

    bots study keygen --out /etc/bots/audit          # audit.key (private, mode 600) and audit.pub
"""

from __future__ import annotations

import base64
import os
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

SIGNING_KEY_ENV = "BOTS_AUDIT_SIGNING_KEY"


class SigningError(ValueError):
    """A key that cannot be read or used, in words naming the file."""


def generate_key(prefix: str | Path) -> tuple[Path, Path]:
    """A new key pair: ``PREFIX.key`` (PKCS#8 PEM, created mode 600, never overwritten) and ``PREFIX.pub``."""
    private, public = Path(f"{prefix}.key"), Path(f"{prefix}.pub")
    for p in (private, public):
        if p.exists():
            raise SigningError(f"{p}: already exists; a key is never overwritten (choose another --out)")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(private, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(pem)
    public.write_bytes(key.public_key().public_bytes(serialization.Encoding.PEM,
                                                     serialization.PublicFormat.SubjectPublicKeyInfo))
    return private, public


def _read(path: str | Path, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise SigningError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


def _load(path: str | Path, what: str, read, kind: type, fix: str):
    """The Ed25519 key of ``kind`` in the PEM file ``path`` (``read(bytes)`` parses it); SigningError saying ``fix``."""
    try:
        key = read(_read(path, what))
    except (ValueError, TypeError) as exc:
        raise SigningError(f"{path}: not a usable PEM {what} ({exc}); {fix}") from None
    if not isinstance(key, kind):
        raise SigningError(f"{path}: not an Ed25519 {what}; {fix}")
    return key


def load_private(path: str | Path) -> Ed25519PrivateKey:
    return _load(path, "signing key", lambda b: serialization.load_pem_private_key(b, password=None),
                 Ed25519PrivateKey, "make one with `bots study keygen` (unencrypted)")


def load_public(path: str | Path) -> Ed25519PublicKey:
    return _load(path, "public key", serialization.load_pem_public_key, Ed25519PublicKey,
                 "give the .pub file `bots study keygen` wrote")


def _message(time: str, file: str, head: str) -> bytes:
    return f"{time}\t{file}\t{head}".encode()


def sign(key: Ed25519PrivateKey, time: str, file: str, head: str) -> str:
    """The signature of one head-log line, base64."""
    return base64.b64encode(key.sign(_message(time, file, head))).decode("ascii")


def signed_heads(log: str | Path, file: str | Path, public: Ed25519PublicKey) -> tuple[list[str], list[str]]:
    """``(heads, problems)``: the heads ``log`` holds for the study ``file`` in order, and each line for that
    file that the key did not sign (unsigned, edited, or signed by another key)."""
    target = str(Path(file).resolve())
    heads, problems = [], []
    text = _read(log, "head log").decode("utf-8", errors="replace")
    for n, line in enumerate(text.splitlines(), start=1):
        parts = line.split("\t")
        if len(parts) < 3 or parts[1] != target:
            continue
        time, _, head = parts[0], parts[1], parts[2].strip()
        sig = parts[3].strip() if len(parts) > 3 else ""
        try:
            public.verify(base64.b64decode(sig, validate=True), _message(time, target, head))
        except (InvalidSignature, ValueError):
            problems.append(f"line {n} of {log} ({head[:24]}...) is " + ("not signed" if not sig else
                                                                        "not signed by this key") +
                            ": the head log was edited or written without the deployment's key")
            continue
        heads.append(head)
    return heads, problems
