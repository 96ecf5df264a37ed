"""Sign-in for a study team, in Chromium: Streamlit's own ``st.login`` against a local OpenID Connect provider.

The provider (``oidc_provider.py``, Authlib's server classes on 127.0.0.1) is started by the test; the
dashboard is ``streamlit run app/main.py`` with an ``[auth]`` section in a secrets file of its own. Two
people in two browser contexts:

* without signing in nothing but the sign-in page is served;
* Ada signs in (the provider's form), creates a study - she owns it, and its audit trail names her by
  name, subject and issuer;
* Bob signs in: he sees none of Ada's studies;
* Ada adds Bob by e-mail as a viewer: Bob sees the study but no Propose or Record control;
* Ada makes Bob a coordinator: Bob proposes round 0, and the event is his;
* Ada saves a design in her workspace: Bob's workspace shows none of it;
* Ada signs out and is back at the sign-in page.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

import pytest
from browser_testing import CHROMIUM_ARGS, free_port, full_page_screenshot, streamlit_server, watch_runs
from browser_testing import fill as _fill
from browser_testing import go as _go
from browser_testing import idle as _idle
from browser_testing import no_errors as _no_errors
from browser_testing import pick as _pick

from bots_engine import storage

CHROMIUM = Path("/usr/bin/chromium")
IN_CI = bool(os.environ.get("CI"))
if not IN_CI:
    pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no Chromium at /usr/bin/chromium (apt-get install "
                                                                  "chromium) - the browser test needs it")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
else:
    from playwright import sync_api

from oidc_provider import oidc_provider  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _screenshot(page, name: str) -> None:
    """tests/artifacts/NAME.png, and with BOTS_UPDATE_SCREENSHOTS=1 the committed docs/screenshots/NAME.png."""
    path = ROOT / "tests" / "artifacts" / f"{name}.png"
    full_page_screenshot(page, path)
    if os.environ.get("BOTS_UPDATE_SCREENSHOTS") == "1":
        (ROOT / "docs" / "screenshots").mkdir(parents=True, exist_ok=True)
        (ROOT / "docs" / "screenshots" / f"{name}.png").write_bytes(path.read_bytes())


PEOPLE = {"ada": {"sub": "u-ada", "name": "Ada Lovelace", "email": "ada@example.org"},
          "bob": {"sub": "u-bob", "name": "Bob Hill", "email": "bob@example.org"}}


@pytest.fixture(scope="module")
def team(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("signin")
    port = free_port()
    app_url = f"http://127.0.0.1:{port}"
    with oidc_provider(PEOPLE, redirect_uris=[app_url + "/oauth2callback"]) as idp:
        secrets_file = tmp / "secrets.toml"
        secrets_file.write_text(
            "[auth]\n"
            f'redirect_uri = "{app_url}/oauth2callback"\n'
            f'cookie_secret = "{secrets.token_urlsafe(32)}"\n'
            f'client_id = "{idp.client_id}"\n'
            f'client_secret = "{idp.client_secret}"\n'
            f'server_metadata_url = "{idp.metadata_url}"\n', encoding="utf-8")
        with streamlit_server(tmp, port=port, args=("--secrets.files", str(secrets_file))) as server:
            yield {"url": server["url"], "idp": idp, "studies": tmp / "studies"}


def _sign_in(page, url: str, login: str) -> None:
    page.goto(url)
    page.get_by_role("button", name="Sign in").first.click()
    page.get_by_role("heading", name="Test identity provider").wait_for(timeout=60_000)
    page.get_by_label("Person").select_option(login)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_text(f"Signed in as {PEOPLE[login]['name']}").first.wait_for(timeout=90_000)
    _idle(page)


def _open_studies(page) -> None:
    _go(page, "Run a study", "Run a study")
    _no_errors(page)


def _members(page):
    """The Members section of the open study, with its form (an owner's)."""
    page.get_by_role("heading", name="Members: who may do what").first.wait_for(timeout=30_000)
    page.get_by_role("button", name="Save the member").wait_for(timeout=30_000)


def _give_role(page, who: str, role: str) -> None:
    _fill(page, "Person", who)
    _pick(page, "study.member_role", role)
    page.get_by_role("button", name="Save the member").click()
    page.get_by_text(f"email:{who} is now {role}.").first.wait_for(timeout=60_000)
    _idle(page)


def test_a_team_signs_in_and_each_person_sees_and_does_what_their_role_allows(team):
    url, idp = team["url"], team["idp"]
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            ada = browser.new_context().new_page()
            bob = browser.new_context().new_page()
            for page in (ada, bob):
                watch_runs(page)
                page.set_default_timeout(60_000)

            # no sign-in, no app: only the sign-in page (no page navigation, no studies)
            ada.goto(url)
            ada.get_by_role("button", name="Sign in").wait_for()
            assert ada.locator('[data-testid="stSidebarNav"]').count() == 0
            assert ada.get_by_text("Run a study").count() == 0
            _screenshot(ada, "10-sign-in")

            _sign_in(ada, url, "ada")
            _open_studies(ada)
            _fill(ada, "New study file name", "trial-a")
            ada.get_by_role("button", name="Create study file").click()
            ada.get_by_text("Created ").first.wait_for()
            _idle(ada)
            ada.get_by_role("button", name="Propose round 0").wait_for()  # the owner may propose
            db = team["studies"] / "trial-a.db"
            ada_id = f"u-ada at {idp.issuer}"
            events = storage.status(db)["events"]  # read as the operator (local): every study
            assert [(e["kind"], e["actor"]) for e in events] == [("create", f"Ada Lovelace [{ada_id}]"),
                                                                 ("member", f"Ada Lovelace [{ada_id}]")]
            assert storage.status(db)["members"] == [{"person": ada_id, "name": "Ada Lovelace", "role": "owner"}]

            # Bob: signed in, none of Ada's studies
            _sign_in(bob, url, "bob")
            _open_studies(bob)
            bob.get_by_text("No study of yours").first.wait_for()
            assert bob.get_by_text("trial-a").count() == 0

            # Ada adds Bob (by the e-mail address his provider verified) as a viewer
            _members(ada)
            _give_role(ada, "bob@example.org", "viewer")
            bob.reload()
            _idle(bob)
            bob.get_by_role("heading", name="Study: tiny-demo").or_(bob.get_by_role("heading", name="Study:")).first \
                .wait_for()
            bob.get_by_text("You are viewer of this study").first.wait_for()
            assert bob.get_by_role("button", name="Propose round 0").count() == 0
            assert bob.get_by_role("button", name="Record this log").count() == 0
            _no_errors(bob)
            _screenshot(bob, "11-run-a-study-as-viewer")

            # ... then a coordinator: Bob proposes round 0, and the audit trail says it was he
            _give_role(ada, "bob@example.org", "coordinator")
            bob.reload()
            _idle(bob)
            bob.get_by_role("button", name="Propose round 0").click()
            bob.get_by_role("button", name="assignments.csv").wait_for(timeout=90_000)
            _idle(bob)
            _no_errors(bob)
            events = storage.status(db)["events"]
            assert [e["kind"] for e in events] == ["create", "member", "member", "member", "propose"]
            assert events[-1]["actor"] == f"Bob Hill [u-bob at {idp.issuer}]"
            assert events[2]["actor"] == events[3]["actor"] == f"Ada Lovelace [{ada_id}]"  # Ada gave the roles

            # personal workspaces: Ada's saved design is hers; Bob's workspace has none of it
            _go(ada, "My workspace", "My workspace")
            _fill(ada, "Save the current design as", "ada-plan")
            ada.get_by_role("button", name="Save to my workspace").click()
            ada.get_by_text("Saved the current design as ada-plan.").first.wait_for()
            _go(bob, "My workspace", "My workspace")
            bob.get_by_text("No saved designs yet.").first.wait_for()
            assert bob.get_by_text("ada-plan").count() == 0
            _no_errors(bob)
            _go(ada, "My workspace", "My workspace")
            _screenshot(ada, "12-my-workspace")

            # Ada signs out: back to the sign-in page
            ada.get_by_role("button", name="Sign out").click()
            ada.get_by_role("button", name="Sign in").wait_for()
            assert ada.get_by_text("Signed in as").count() == 0
            assert idp.sign_ins == ["ada", "bob"]
        finally:
            browser.close()
