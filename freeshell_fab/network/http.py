"""A small JSON-over-HTTP client for printer servers (stdlib ``http.client``, no extra dependency).

Every transport failure becomes one :class:`~freeshell_fab.errors.PrinterError` line naming the
destination and the cause: ``connection refused``, ``no answer within 10 s (timeout)``, ``TLS
failed``, ``cannot reach``; an HTTP 401/403 becomes ``the API key was refused (HTTP 403)``. The
caller sees other statuses and decides (409 "printer busy" means something to OctoPrint). Headers
(the API key among them) are never part of a message.

HTTP digest authentication (:class:`DigestAuth`: RFC 7616 with ``qop=auth``, and the older RFC 2069
form without ``qop`` that printer firmware speaks; MD5 or MD5-sess) answers a server's 401 challenge; once a
challenge is known, later requests carry the answer from the start, so a large upload is not sent
twice.

Example
-------
A client holds the server and its headers; ``client.request("GET", "/api/version")`` returns
(status, parsed JSON). The digest answer to a challenge without ``qop`` (RFC 2069, as the Prusa
firmware asks) is a pure function of it:

>>> client = HttpClient("octoprint://octopi.local", "octopi.local", 80, tls=False, headers={"X-Api-Key": "0123456789ABCDEF"})
>>> auth = DigestAuth("maker", "secret")
>>> auth, auth.take('Digest realm="Printer API", nonce="dcd98b7102dd2f0e8b11d0f600bfb0c093"')
(DigestAuth('maker'), True)
>>> auth.header("GET", "/api/version")
'Digest username="maker", realm="Printer API", nonce="dcd98b7102dd2f0e8b11d0f600bfb0c093", uri="/api/version", response="de31a8e1eba0fefe9e6e43173fcce908"'
>>> error_text({"error": {"message": "File not found"}}), error_text({"error": "Invalid API key"})
('File not found', 'Invalid API key')
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import re
import socket
import ssl
import uuid
from typing import Any

from freeshell_fab.errors import PrinterError

TIMEOUT_S = 10.0
UPLOAD_TIMEOUT_S = 120.0


class DigestAuth:
    """HTTP digest credentials for one server: answers its ``WWW-Authenticate: Digest`` challenge.

    With ``qop="auth"`` in the challenge (RFC 7616, as Prusa's Python PrusaLink asks) the answer
    carries ``qop``, a counter and a client nonce; without it (RFC 2069, as the Prusa firmware's
    PrusaLink asks) only the response hash. MD5, or MD5-sess (the Python PrusaLink's)."""

    def __init__(self, username: str, password: str):
        self.username, self._password = username, password
        self.challenge: dict[str, str] | None = None
        self._count = 0

    def __repr__(self) -> str:  # never the password
        return f"DigestAuth({self.username!r})"

    def take(self, header: str | None) -> bool:
        """Remember the challenge of a 401's ``WWW-Authenticate`` header; False when it is not
        a digest challenge (or there is none)."""
        if not header or not header.lstrip().lower().startswith("digest"):
            return False
        fields = {key.lower(): quoted or bare
                  for key, quoted, bare in re.findall(r'(\w+)=(?:"([^"]*)"|([^\s,]*))', header.split(None, 1)[1])}
        if "nonce" not in fields:
            return False
        self.challenge, self._count = fields, 0
        return True

    def header(self, method: str, uri: str) -> str:
        """The ``Authorization`` header for one request (a challenge must be known)."""
        c, md5 = self.challenge, _md5
        ha1 = md5(f"{self.username}:{c.get('realm', '')}:{self._password}")
        ha2 = md5(f"{method}:{uri}")
        cnonce = os.urandom(8).hex()
        if c.get("algorithm", "").lower().endswith("-sess"):  # MD5-sess: the Python PrusaLink's
            ha1 = md5(f"{ha1}:{c['nonce']}:{cnonce}")
        fields = {"username": self.username, "realm": c.get("realm", ""), "nonce": c["nonce"], "uri": uri}
        if "auth" in [q.strip() for q in c.get("qop", "").split(",")]:
            self._count += 1
            count = f"{self._count:08x}"
            fields["response"] = md5(f"{ha1}:{c['nonce']}:{count}:{cnonce}:auth:{ha2}")
            fields.update(qop="auth", nc=count, cnonce=cnonce)
        else:
            fields["response"] = md5(f"{ha1}:{c['nonce']}:{ha2}")
            if c.get("algorithm", "").lower().endswith("-sess"):
                fields["cnonce"] = cnonce
        for echoed in ("opaque", "algorithm"):
            if echoed in c:
                fields[echoed] = c[echoed]
        unquoted = ("qop", "nc", "algorithm")
        return "Digest " + ", ".join(f"{k}={v}" if k in unquoted else f'{k}="{v}"' for k, v in fields.items())


class HttpClient:
    """JSON requests to one server; ``label`` names it in errors (never a credential).

    ``digest`` answers 401 challenges (see :class:`DigestAuth`); ``refused_hint`` ends the message
    of a 401/403 (which option holds the credential)."""

    def __init__(self, label: str, host: str, port: int, tls: bool, headers: dict[str, str],
                 timeout_s: float = TIMEOUT_S, digest: DigestAuth | None = None,
                 refused_hint: str = "check --api-key"):
        self.label, self.host, self.port, self.tls = label, host, port, tls
        self.headers, self.timeout_s = headers, timeout_s
        self.digest, self.refused_hint = digest, refused_hint

    def request(self, method: str, path: str, json_body: Any = None, form: dict[str, str] | None = None,
                file: tuple[str, bytes] | None = None, timeout_s: float | None = None,
                body: bytes | None = None, headers: dict[str, str] | None = None) -> tuple[int, Any]:
        """Send one request; return (HTTP status, parsed JSON body or the text, None when empty).

        ``json_body`` is sent as JSON; ``form`` and ``file`` (field ``file``: name, bytes) as
        multipart/form-data; ``body`` as it is, with the request's own ``headers``. Raises
        PrinterError for a transport failure or HTTP 401/403."""
        sent = {**self.headers, **(headers or {})}
        if json_body is not None:
            body = json.dumps(json_body).encode()
            sent["Content-Type"] = "application/json"
        elif form is not None or file is not None:
            body, sent["Content-Type"] = multipart(form or {}, file)
        timeout = timeout_s or self.timeout_s
        for attempt in range(3):  # a digest challenge, then a stale nonce, may ask once each
            if self.digest is not None and self.digest.challenge is not None:
                sent["Authorization"] = self.digest.header(method, path)
            status, challenge, raw = self._send(method, path, body, sent, timeout)
            if status != 401 or self.digest is None or attempt == 2:
                break
            known = self.digest.challenge is not None and "Authorization" in sent
            if not self.digest.take(challenge) or (known and self.digest.challenge.get("stale", "").lower() != "true"):
                break  # no digest asked, or the answer to a fresh challenge was refused
        if status in (401, 403):
            digest_refused = self.digest is not None and "Authorization" in sent
            what = "the password was refused" if digest_refused else "the API key was refused"
            raise PrinterError(f"{self.label}: {what} (HTTP {status}); {self.refused_hint}")
        return status, _decode(raw)

    def _send(self, method: str, path: str, body: bytes | None, headers: dict[str, str],
              timeout: float) -> tuple[int, str | None, bytes]:
        """One exchange: (status, ``WWW-Authenticate`` header, body bytes)."""
        connection = (http.client.HTTPSConnection(self.host, self.port, timeout=timeout) if self.tls
                      else http.client.HTTPConnection(self.host, self.port, timeout=timeout))
        try:
            try:
                connection.request(method, path, body=body, headers=headers)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the server answered before it read the whole body (a refused upload): read that answer
            reply = connection.getresponse()
            return reply.status, reply.getheader("WWW-Authenticate"), reply.read()
        except ConnectionRefusedError:
            raise PrinterError(f"{self.label}: connection refused (is the server running on port {self.port}?)") from None
        except (socket.timeout, TimeoutError):
            raise PrinterError(f"{self.label}: no answer within {timeout:g} s (timeout)") from None
        except ssl.SSLError as error:
            raise PrinterError(f"{self.label}: TLS failed ({error.reason or error})") from None
        except (OSError, http.client.HTTPException) as error:
            raise PrinterError(f"{self.label}: cannot reach the server ({error.strerror or type(error).__name__})") from None
        finally:
            connection.close()


def multipart(form: dict[str, str], file: tuple[str, bytes] | None) -> tuple[bytes, str]:
    """Encode ``form`` fields and an optional ``file`` part (name, bytes) as multipart/form-data;
    returns (body, Content-Type header)."""
    boundary = uuid.uuid4().hex
    chunks = []
    for name, value in form.items():
        chunks.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n'.encode())
    if file is not None:
        filename, data = file
        chunks.append(f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{filename}"\r\n'
                      "Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    chunks.append(f"--{boundary}--\r\n".encode())
    return b"".join(chunks), f"multipart/form-data; boundary={boundary}"


def error_text(body: Any) -> str:
    """The server's own words from an error body (OctoPrint ``{"error": ...}``, Moonraker
    ``{"error": {"message": ...}}``, or plain text), on one line."""
    if isinstance(body, dict):
        error = body.get("error", body)
        if isinstance(error, dict):
            error = error.get("message", error)
        body = error
    return " ".join(str(body).split())[:200]


def _md5(text: str) -> str:
    return hashlib.md5(text.encode()).hexdigest()


def _decode(raw: bytes) -> Any:
    if not raw:
        return None
    try:
        return json.loads(raw)
    except ValueError:
        return raw.decode("utf-8", errors="replace")
