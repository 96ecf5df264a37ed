"""Which Dask schedulers a sweep may use, and connecting to one safely: server configuration, not free text.

A Dask scheduler can run code in whatever connects to it (a result it hands back is unpickled by
the client), so the schedulers a server may use are *configured*, never typed into a page:

* ``BOTS_DASK_SCHEDULERS`` - ``name=tcp://host:port,other=tls://host:port``;
* ``BOTS_DASK_SCHEDULERS_FILE`` - a TOML file with a ``[schedulers]`` table: ``name = "tls://host:port"``.

Both are read at call time (:func:`configured_schedulers`); a name may appear in both only with the
same address. ``bots sweep --scheduler`` takes a configured name or an address (the command line
is the user's own choice); the dashboard offers the local cluster and the configured names only.

:func:`check_address` normalises and validates an address before anything connects (``tcp://`` or
``tls://``, a host, a port 1-65535; a bare ``host:port`` is tcp). :func:`connect` then connects with
Dask's security settings (``distributed.comm.tls.*`` in the Dask config, or the matching
``DASK_DISTRIBUTED__COMM__TLS__...`` variables) after a bounded *probe*: it reads the greeting a
Dask scheduler sends on every new connection - at most 64 KiB - and checks that it is one, so a
listener that is not a Dask scheduler is one message instead of Dask reading its bytes as a frame
length (an HTTP server's ``HTTP/1.1`` is a length of 3.5 EiB, which Dask then tries to allocate).
Every failure is a :class:`SchedulerError` (a :class:`~bots_engine.config.ConfigError`).
"""

from __future__ import annotations

import ipaddress
import os
import re
import socket
import ssl
import struct
import time
import tomllib
from pathlib import Path

from ..config import ConfigError

ENV_VAR = "BOTS_DASK_SCHEDULERS"
FILE_ENV_VAR = "BOTS_DASK_SCHEDULERS_FILE"
SCHEMES = ("tcp", "tls")
ALLOWED = "tcp://HOST:PORT or tls://HOST:PORT (a bare HOST:PORT means tcp; PORT 1-65535)"
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
MAX_FILE_BYTES = 65_536
MAX_GREETING_BYTES = 65_536  # a scheduler's greeting is about 60 bytes
_HOST_RE = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}"
                      r"[A-Za-z0-9])?)*\.?$")
TLS_SETTINGS = ("distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and distributed.comm.tls.client.key "
                "(in a Dask config file, or DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT and DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY)")


class SchedulerError(ConfigError):
    """A scheduler address or configuration that cannot be used, or a scheduler that did not answer."""


def check_address(address: str) -> str:
    """``address`` as ``scheme://host:port`` (tcp or tls), or :class:`SchedulerError` naming it and the allowed form."""
    if not isinstance(address, str):
        raise SchedulerError([f"scheduler address {address!r}: not text; give {ALLOWED}"])
    text = address.strip()
    bad = SchedulerError([f"scheduler address {address!r}: not a Dask scheduler address; give {ALLOWED}"])
    if not text or len(text) > 300 or any(ch.isspace() or not ch.isprintable() for ch in text):
        raise bad
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise SchedulerError([f"scheduler address {address!r}: the scheme {scheme + '://'!r} is not allowed; give "
                              f"{ALLOWED}"])
    if any(ch in rest for ch in "/?#@"):
        raise bad
    if rest.startswith("["):  # [IPv6]:port
        host, close, tail = rest[1:].partition("]")
        if not close or not tail.startswith(":"):
            raise bad
        port_text = tail[1:]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise bad from None
        shown = f"[{host}]"
    else:
        host, colon, port_text = rest.rpartition(":")
        if not colon or not host:
            raise bad
        if not _HOST_RE.match(host):
            raise bad
        shown = host
    if not (port_text.isascii() and port_text.isdigit()) or not 1 <= int(port_text) <= 65535:
        raise SchedulerError([f"scheduler address {address!r}: the port must be a whole number 1-65535; give {ALLOWED}"])
    return f"{scheme}://{shown}:{int(port_text)}"


def _parse_env(value: str) -> dict[str, str]:
    out: dict[str, str] = {}
    problems = []
    for raw in value.split(","):
        entry = raw.strip()
        if not entry:
            continue
        name, eq, address = entry.partition("=")
        name, address = name.strip(), address.strip()
        if not eq or not NAME_RE.match(name):
            problems.append(f"{ENV_VAR}: entry {entry!r}: give NAME=ADDRESS, NAME of letters, digits, '-', '_' or '.' "
                            f"(e.g. {ENV_VAR}=gpu=tls://10.0.0.5:8786,cpu=tcp://10.0.0.6:8786)")
            continue
        try:
            normal = check_address(address)
        except SchedulerError as exc:
            problems += [f"{ENV_VAR}: entry {entry!r}: {p}" for p in exc.problems]
            continue
        if name in out and out[name] != normal:
            problems.append(f"{ENV_VAR}: the name {name!r} is given twice with different addresses")
        out[name] = normal
    if problems:
        raise SchedulerError(problems)
    return out


def _parse_file(path_text: str) -> dict[str, str]:
    path = Path(path_text).expanduser()
    where = f"{FILE_ENV_VAR}={path_text}"
    if not path.is_file():
        raise SchedulerError([f"{where}: no such file (give a TOML file with a [schedulers] table: "
                              'name = "tls://host:port")'])
    if path.stat().st_size > MAX_FILE_BYTES:
        raise SchedulerError([f"{where}: too large for a scheduler list (at most {MAX_FILE_BYTES:,} bytes)"])
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise SchedulerError([f"{where}: not a valid TOML file ({exc})"]) from None
    extra = sorted(set(data) - {"schedulers"})
    table = data.get("schedulers", {})
    problems = []
    if extra:
        problems.append(f"{where}: unknown key(s) {extra}; the file holds one [schedulers] table")
    if not isinstance(table, dict):
        raise SchedulerError(problems + [f"{where}: schedulers must be a table: [schedulers] name = \"tls://host:port\""])
    out = {}
    for name, address in table.items():
        if not NAME_RE.match(str(name)):
            problems.append(f"{where}: scheduler name {name!r}: use letters, digits, '-', '_' or '.' (at most 64)")
            continue
        if not isinstance(address, str):
            problems.append(f"{where}: scheduler {name!r}: the address must be text, e.g. \"tls://host:8786\"")
            continue
        try:
            out[name] = check_address(address)
        except SchedulerError as exc:
            problems += [f"{where}: scheduler {name!r}: {p}" for p in exc.problems]
    if problems:
        raise SchedulerError(problems)
    return out


def configured_schedulers() -> dict[str, str]:
    """``{name: address}`` from ``$BOTS_DASK_SCHEDULERS`` and the file ``$BOTS_DASK_SCHEDULERS_FILE`` (read now).

    Empty when neither is set; :class:`SchedulerError` naming the variable or file, the entry and
    what is allowed when an entry is bad, or when a name has two different addresses.
    """
    from_file = _parse_file(os.environ[FILE_ENV_VAR]) if os.environ.get(FILE_ENV_VAR, "").strip() else {}
    from_env = _parse_env(os.environ.get(ENV_VAR, ""))
    clash = sorted(n for n in set(from_env) & set(from_file) if from_env[n] != from_file[n])
    if clash:
        raise SchedulerError([f"{ENV_VAR} and {FILE_ENV_VAR}: scheduler(s) {clash} have different addresses in each; "
                              "give each name one address"])
    return {**from_file, **from_env}


def resolve(value: str) -> tuple[str, str]:
    """``(label, address)`` of a configured scheduler name or an address (checked, not yet connected)."""
    text = str(value).strip()
    known = configured_schedulers()
    if text in known:
        return text, known[text]
    try:
        return text, check_address(text)
    except SchedulerError as exc:
        if NAME_RE.match(text):
            configured = ", ".join(sorted(known)) if known else f"none; set ${ENV_VAR} or ${FILE_ENV_VAR}"
            raise SchedulerError([f"scheduler {value!r}: not a configured scheduler name (configured: {configured}) "
                                  f"and not an address ({ALLOWED})"]) from None
        raise exc from None


def _security(address: str):
    from distributed.security import Security

    try:
        security = Security()
        args = security.get_connection_args("client")
    except (OSError, ssl.SSLError, ValueError, TypeError) as exc:
        raise SchedulerError([f"scheduler {address}: Dask's TLS settings cannot be used ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:200]}); check {TLS_SETTINGS}"]) from None
    tls = address.startswith("tls://")
    if tls and args.get("ssl_context") is None:
        raise SchedulerError([f"scheduler {address}: a tls:// address needs Dask's TLS settings, and none are set: set "
                              f"{TLS_SETTINGS}"])
    if not tls and args.get("require_encryption"):
        raise SchedulerError([f"scheduler {address}: Dask is set to require encryption "
                              "(distributed.comm.require-encryption); use the scheduler's tls:// address"])
    return security, args.get("ssl_context") if tls else None


def _no_answer(address: str, timeout: float, why: str) -> SchedulerError:
    return SchedulerError([f"no Dask scheduler answered at {address} within {timeout:g} s ({why}); start one with "
                           "`dask scheduler` (and workers with `dask worker ADDRESS`), or check the address"])


def probe(address: str, timeout: float = 10, ssl_context: ssl.SSLContext | None = None) -> None:
    """Read the greeting a Dask endpoint sends on connect (at most 64 KiB) and check it; :class:`SchedulerError` if not."""
    import msgpack

    address = check_address(address)
    rest = address.split("://", 1)[1]
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    deadline = time.monotonic() + timeout

    def left() -> float:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("timed out")
        return remaining

    def read_exactly(sock, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            sock.settimeout(left())
            chunk = sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("the connection was closed before a Dask greeting")
            buf += chunk
        return bytes(buf)

    try:
        raw = socket.create_connection((host, int(port)), timeout=timeout)
    except TimeoutError:
        raise _no_answer(address, timeout, "the connection timed out") from None
    except ConnectionRefusedError:
        raise _no_answer(address, timeout, "connection refused: nothing listens there") from None
    except OSError as exc:
        raise _no_answer(address, timeout, f"{type(exc).__name__}: {' '.join(str(exc).split())[:120]}") from None
    try:
        sock = raw
        if ssl_context is not None:
            raw.settimeout(left())
            sock = ssl_context.wrap_socket(raw, server_hostname=host if ssl_context.check_hostname else None)
        head = read_exactly(sock, 8)
        (size,) = struct.unpack("<Q", head)
        if not 16 <= size <= MAX_GREETING_BYTES:
            raise ValueError(f"its first bytes {head[:8]!r} are not a Dask greeting")
        body = read_exactly(sock, size)
        (frames,) = struct.unpack_from("<Q", body, 0)
        if not 1 <= frames <= 16 or 8 * (frames + 1) > size:
            raise ValueError("what it sent is not a Dask greeting")
        lengths = struct.unpack_from(f"<{frames}Q", body, 8)
        if sum(lengths) != size - 8 * (frames + 1):
            raise ValueError("what it sent is not a Dask greeting")
        info = msgpack.unpackb(body[8 * (frames + 1): 8 * (frames + 1) + lengths[0]], raw=False)
        if not isinstance(info, dict) or "pickle-protocol" not in info or "python" not in info:
            raise ValueError("what it sent is not a Dask greeting")
    except TimeoutError:
        raise _no_answer(address, timeout, "it accepted the connection but sent no Dask greeting: not a Dask "
                                           "scheduler?") from None
    except ssl.SSLError as exc:
        raise _no_answer(address, timeout, f"the TLS handshake failed: {exc.reason or exc}") from None
    except (ValueError, struct.error, ConnectionError, OSError, Exception) as exc:  # noqa: BLE001 - any other reply
        raise _no_answer(address, timeout, f"something listens there but it is not a Dask scheduler: "
                                           f"{' '.join(str(exc).split())[:120]}") from None
    finally:
        try:
            raw.close()
        except OSError:
            pass


def connect(address: str, timeout: float = 10):
    """A ``distributed.Client`` of the scheduler at ``address`` (checked, probed, then connected with Dask's TLS settings).

    Any failure - a bad address, TLS asked for but not configured, nothing listening, a listener
    that is not a Dask scheduler, a timeout - is one :class:`SchedulerError`: "no Dask scheduler
    answered at ADDRESS within N s (why)". Connecting to a scheduler trusts it: it can run code in
    this process (configure only schedulers you control; use TLS across machines).
    """
    address = check_address(address)
    timeout = float(timeout)
    if not 0 < timeout <= 600:
        raise SchedulerError([f"scheduler timeout {timeout!r}: give 0 < seconds <= 600"])
    security, ssl_context = _security(address)
    probe(address, timeout, ssl_context)
    from distributed import Client

    try:
        return Client(address, timeout=f"{timeout}s", security=security, set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - a refused, timed-out, odd or hostile answer: one message
        why = f"{type(exc).__name__}: {' '.join(str(exc).split())[:160]}"
        raise _no_answer(address, timeout, why) from None
