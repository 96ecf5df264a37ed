"""A small OpenID Connect provider for the sign-in tests, on 127.0.0.1, built on Authlib's server classes.

The tests sign in to the real dashboard (``streamlit run app/main.py`` with an ``[auth]`` section)
through Streamlit's own ``st.login``, and Streamlit's OIDC client talks to this provider as it would to
Keycloak or Entra: discovery document, authorization endpoint (a sign-in form where the test picks a
person), token endpoint (authorization code with PKCE S256, client secret), JWKS (an RSA key made per
provider) and userinfo. Authlib's ``AuthorizationServer``, ``AuthorizationCodeGrant``, ``OpenIDCode``
and ``CodeChallenge`` do the protocol; this module only stores codes and tokens in memory and speaks
HTTP with the standard library's threading server.

    with oidc_provider({"ada": {"name": "Ada Lovelace", "email": "ada@example.org"}}) as idp:
        idp.issuer, idp.metadata_url, idp.client_id, idp.client_secret
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from html import escape
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qsl, urlencode, urlsplit

# the provider runs on http://127.0.0.1 (a test): Authlib refuses plain HTTP otherwise
os.environ.setdefault("AUTHLIB_INSECURE_TRANSPORT", "1")

from authlib.oauth2.rfc6749 import AuthorizationServer, ClientMixin, OAuth2Request  # noqa: E402
from authlib.oauth2.rfc6749.grants import AuthorizationCodeGrant  # noqa: E402
from authlib.oauth2.rfc6749.requests import BasicOAuth2Payload, JsonPayload, JsonRequest  # noqa: E402
from authlib.oauth2.rfc6750 import BearerTokenGenerator  # noqa: E402
from authlib.oauth2.rfc7636 import CodeChallenge  # noqa: E402
from authlib.oidc.core import UserInfo  # noqa: E402
from authlib.oidc.core.grants import OpenIDCode  # noqa: E402
from joserfc.jwk import RSAKey  # noqa: E402


@dataclass
class _Client(ClientMixin):
    client_id: str
    client_secret: str
    redirect_uris: list[str]

    def get_client_id(self):
        return self.client_id

    def get_default_redirect_uri(self):
        return self.redirect_uris[0] if self.redirect_uris else None

    def get_allowed_scope(self, scope):
        allowed = {"openid", "profile", "email"}
        return " ".join(s for s in (scope or "").split() if s in allowed)

    def check_redirect_uri(self, redirect_uri):
        return not self.redirect_uris or redirect_uri in self.redirect_uris

    def check_client_secret(self, client_secret):
        return secrets.compare_digest(client_secret, self.client_secret)

    def check_endpoint_auth_method(self, method, endpoint):
        return method in ("client_secret_basic", "client_secret_post")

    def check_response_type(self, response_type):
        return response_type == "code"

    def check_grant_type(self, grant_type):
        return grant_type == "authorization_code"


@dataclass
class _Code:
    code: str
    client_id: str
    redirect_uri: str
    scope: str
    user: dict
    nonce: str | None
    code_challenge: str | None
    code_challenge_method: str | None
    auth_time: int = field(default_factory=lambda: int(time.time()))

    # AuthorizationCodeMixin and what OpenIDCode asks of a code
    def get_redirect_uri(self):
        return self.redirect_uri

    def get_scope(self):
        return self.scope

    def get_nonce(self):
        return self.nonce

    def get_auth_time(self):
        return self.auth_time

    def get_acr(self):
        return None

    def get_amr(self):
        return None


class _Response:
    def __init__(self, status: int, body, headers):
        self.status, self.body, self.headers = status, body, dict(headers)


class _Request(OAuth2Request):
    """A request as Authlib's grants read it: the query (``args``), the form body (``form``) and both (``payload``)."""

    def __init__(self, method: str, uri: str, headers: dict, args: dict, form: dict):
        super().__init__(method, uri, headers=headers)
        self._args, self._form = args, form
        self.payload = BasicOAuth2Payload({**args, **form})

    @property
    def args(self):
        return self._args

    @property
    def form(self):
        return self._form


class _Server(AuthorizationServer):
    """Authlib's authorization server on plain in-memory dictionaries."""

    def __init__(self, provider: Provider):
        super().__init__(scopes_supported=["openid", "profile", "email"])
        self.provider = provider

    def query_client(self, client_id):
        client = self.provider.client
        return client if client_id == client.client_id else None

    def save_token(self, token, request):
        self.provider.tokens[token["access_token"]] = request.user

    def create_oauth2_request(self, request) -> OAuth2Request:
        return _Request(request["method"], request["uri"], request["headers"], request["args"], request["form"])

    def create_json_request(self, request) -> JsonRequest:
        req = JsonRequest(request["method"], request["uri"], request["headers"])

        class _Payload(JsonPayload):
            data = request["data"]

        req.payload = _Payload()
        return req

    def handle_response(self, status, body, headers):
        return _Response(status, body, headers)

    def send_signal(self, name, *args, **kwargs):
        pass


class _CodeGrant(AuthorizationCodeGrant):
    TOKEN_ENDPOINT_AUTH_METHODS = ["client_secret_basic", "client_secret_post"]

    def save_authorization_code(self, code, request):
        data = request.payload.data
        self.server.provider.codes[code] = _Code(
            code=code, client_id=request.client.client_id, redirect_uri=data.get("redirect_uri", ""),
            scope=request.scope or data.get("scope", ""), user=request.user, nonce=data.get("nonce"),
            code_challenge=data.get("code_challenge"), code_challenge_method=data.get("code_challenge_method"))

    def query_authorization_code(self, code, client):
        item = self.server.provider.codes.get(code)
        return item if item is not None and item.client_id == client.client_id else None

    def delete_authorization_code(self, authorization_code):
        self.server.provider.codes.pop(authorization_code.code, None)

    def authenticate_user(self, authorization_code):
        return authorization_code.user


class _OpenIDCode(OpenIDCode):
    def __init__(self, provider: Provider):
        super().__init__(require_nonce=True)
        self.provider = provider

    def exists_nonce(self, nonce, request):
        return any(c.nonce == nonce for c in self.provider.codes.values())

    def resolve_client_private_key(self, client):
        return self.provider.key

    def get_client_algorithm(self, client):
        return "RS256"

    def get_encode_header(self, client):
        return {"alg": "RS256", "kid": self.provider.key.kid}

    def get_client_claims(self, client):
        return {"iss": self.provider.issuer, "aud": [client.get_client_id()], "exp": int(time.time()) + 3600}

    def generate_user_info(self, user, scope):
        return UserInfo(sub=user["sub"], name=user["name"], email=user.get("email"))


class Provider:
    """The provider's state: its one client, its people, the codes and tokens it issued, its signing key."""

    def __init__(self, users: dict[str, dict], redirect_uris: list[str]):
        self.users = {login: {"sub": info.get("sub", f"user-{login}"), "name": info.get("name", login),
                              "email": info.get("email")} for login, info in users.items()}
        self.client = _Client(client_id="bots-dashboard", client_secret=secrets.token_urlsafe(24),
                              redirect_uris=list(redirect_uris))
        self.key = RSAKey.generate_key(2048, parameters={"kid": secrets.token_hex(4)})
        self.codes: dict[str, _Code] = {}
        self.tokens: dict[str, dict] = {}
        self.sign_ins: list[str] = []  # the logins that signed in, in order
        self.issuer = ""
        self.server = _Server(self)
        self.server.register_token_generator("default", BearerTokenGenerator(lambda *a, **k: secrets.token_urlsafe(32)))
        self.server.register_grant(_CodeGrant, [_OpenIDCode(self), CodeChallenge(required=True)])

    @property
    def client_id(self) -> str:
        return self.client.client_id

    @property
    def client_secret(self) -> str:
        return self.client.client_secret

    @property
    def metadata_url(self) -> str:
        return self.issuer + "/.well-known/openid-configuration"

    def metadata(self) -> dict:
        return {"issuer": self.issuer, "authorization_endpoint": self.issuer + "/authorize",
                "token_endpoint": self.issuer + "/token", "jwks_uri": self.issuer + "/jwks",
                "userinfo_endpoint": self.issuer + "/userinfo", "response_types_supported": ["code"],
                "subject_types_supported": ["public"], "id_token_signing_alg_values_supported": ["RS256"],
                "scopes_supported": ["openid", "profile", "email"], "code_challenge_methods_supported": ["S256"],
                "token_endpoint_auth_methods_supported": ["client_secret_basic", "client_secret_post"],
                "grant_types_supported": ["authorization_code"]}


def _handler(provider: Provider) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, format, *args):  # noqa: A002 - the base class's name
            pass

        def _send(self, status: int, body: bytes | str, headers: dict | None = None,
                  content_type: str = "application/json") -> None:
            data = body.encode() if isinstance(body, str) else body
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            for k, v in (headers or {}).items():
                if k.lower() not in ("content-type", "content-length"):
                    self.send_header(k, v)
            self.end_headers()
            self.wfile.write(data)

        def _json(self, status: int, doc: dict) -> None:
            self._send(status, json.dumps(doc))

        def _authlib(self, response: _Response) -> None:
            body = response.body if isinstance(response.body, str) else json.dumps(response.body or {})
            self._send(response.status, body, response.headers)

        def _request(self, args: dict, form: dict | None = None) -> dict:
            return {"method": self.command, "uri": provider.issuer + self.path, "headers": dict(self.headers),
                    "args": args, "form": form or {}, "data": {**args, **(form or {})}}

        def do_GET(self):  # noqa: N802 - http.server's name
            url = urlsplit(self.path)
            query = dict(parse_qsl(url.query))
            if url.path == "/.well-known/openid-configuration":
                self._json(200, provider.metadata())
            elif url.path == "/jwks":
                self._json(200, {"keys": [provider.key.as_dict(private=False)]})
            elif url.path == "/authorize":
                try:  # check the request before asking who signs in
                    provider.server.get_consent_grant(self._request(query))
                except Exception as exc:  # noqa: BLE001 - shown to the test as a page
                    self._send(400, f"<h1>Refused</h1><p>{escape(str(exc))}</p>", content_type="text/html")
                    return
                options = "".join(f'<option value="{escape(login)}">{escape(u["name"])}</option>'
                                  for login, u in provider.users.items())
                hidden = "".join(f'<input type="hidden" name="{escape(k)}" value="{escape(v)}">' for k, v in query.items())
                page = ("<!doctype html><title>Test identity provider</title><h1>Test identity provider</h1>"
                        f'<form method="post" action="/authorize">{hidden}<label>Person <select name="login">'
                        f'{options}</select></label><button type="submit">Sign in</button></form>')
                self._send(200, page, content_type="text/html")
            elif url.path == "/userinfo":
                token = self.headers.get("Authorization", "").removeprefix("Bearer ").strip()
                user = provider.tokens.get(token)
                if user is None:
                    self._json(401, {"error": "invalid_token"})
                else:
                    self._json(200, {"sub": user["sub"], "name": user["name"], "email": user.get("email")})
            else:
                self._json(404, {"error": "not_found"})

        def do_POST(self):  # noqa: N802 - http.server's name
            length = int(self.headers.get("Content-Length") or 0)
            form = dict(parse_qsl(self.rfile.read(length).decode()))
            url = urlsplit(self.path)
            if url.path == "/authorize":
                login = form.pop("login", "")
                user = provider.users.get(login)
                if user is None:
                    self._send(400, "<h1>Unknown person</h1>", content_type="text/html")
                    return
                request = {**self._request(form, form), "uri": provider.issuer + "/authorize?" + urlencode(form)}
                provider.sign_ins.append(login)
                self._authlib(provider.server.create_authorization_response(request, grant_user=user))
            elif url.path == "/token":
                self._authlib(provider.server.create_token_response(self._request({}, form)))
            else:
                self._json(404, {"error": "not_found"})

    return Handler


@contextlib.contextmanager
def oidc_provider(users: dict[str, dict], redirect_uris: list[str] | None = None) -> Iterator[Provider]:
    """A provider for ``users`` (login -> name, email, optional sub) on a free port of 127.0.0.1, stopped afterwards."""
    provider = Provider(users, redirect_uris or [])
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _handler(provider))
    provider.issuer = f"http://127.0.0.1:{httpd.server_address[1]}"
    thread = threading.Thread(target=httpd.serve_forever, name="oidc-provider", daemon=True)
    thread.start()
    try:
        yield provider
    finally:
        httpd.shutdown()
        httpd.server_close()
