"""Without sign-in the dashboard answers on 127.0.0.1 only: the project's .streamlit/config.toml, as `streamlit run` reads it."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _listening(port: int) -> list[str]:
    """The local addresses of the sockets listening on ``port`` (from /proc/net/tcp and tcp6)."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hexport = local.split(":")
            if state == "0A" and int(hexport, 16) == port:  # 0A: LISTEN
                out.append(address)
    return out


def test_without_sign_in_the_server_listens_on_127_0_0_1_only(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "streamlit", "run", "app/main.py", "--server.headless", "true",
                             "--server.port", str(port)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "BOTS_STUDIES_DIR": str(tmp_path / "s"),
                                 "BOTS_SWEEPS_DIR": str(tmp_path / "w"), "BOTS_CACHE_DIR": str(tmp_path / "c")})
    try:
        deadline = time.time() + 120
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/_stcore/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            assert proc.poll() is None, proc.stdout.read().decode(errors="replace")[-2000:]
            assert time.time() < deadline, "the server did not answer within 120 s"
            time.sleep(0.25)
        addresses = _listening(port)
        assert addresses and set(addresses) == {"0100007F"}, addresses  # 127.0.0.1, nothing on 0.0.0.0 or ::
    finally:
        proc.terminate()
        try:
            out = proc.communicate(timeout=20)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0].decode(errors="replace")
    assert "Network URL" not in out


def test_a_non_local_address_without_sign_in_is_refused_unless_the_operator_allows_it(monkeypatch, tmp_path):
    from app_testing import new_app, texts

    from app import state

    monkeypatch.setattr(state, "server_address", lambda: "0.0.0.0")
    monkeypatch.delenv(state.OPEN_SERVER_ENV, raising=False)
    at = new_app(monkeypatch, tmp_path)
    assert not at.exception
    assert any("This server listens on 0.0.0.0 without sign-in" in e for e in texts(at.error)), texts(at.error)
    assert not at.title and not at.button  # nothing else is served
    monkeypatch.setenv(state.OPEN_SERVER_ENV, "1")
    at = new_app(monkeypatch, tmp_path)
    assert not at.error and at.title[0].value == "Design & simulate a study"
    assert any(c.startswith("Open server without sign-in (BOTS_ALLOW_OPEN_SERVER=1)") for c in texts(at.sidebar.caption))


def test_pages_are_compiled_without_magic(monkeypatch, tmp_path):
    """Magic re-parses each page with ast.parse in the script thread; under CPython 3.11.7 that can race
    with another thread's ast.parse ("AST constructor recursion depth mismatch"). The pages never rely on it."""
    from app_testing import new_app
    from streamlit import config

    at = new_app(monkeypatch, tmp_path, "views/method.py")
    assert not at.exception
    assert config.get_option("runner.magicEnabled") is False
    assert config.get_option("runner.postScriptGC") is False  # a full collection per rerun cost most server CPU
