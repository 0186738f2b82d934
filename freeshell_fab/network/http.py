"""A small JSON-over-HTTP client for printer servers (stdlib ``http.client``, no extra dependency).

Every transport failure becomes one :class:`~freeshell_fab.errors.PrinterError` line naming the
destination and the cause: ``connection refused``, ``no answer within 10 s (timeout)``, ``TLS
failed``, ``cannot reach``; an HTTP 401/403 becomes ``the API key was refused (HTTP 403)``. The
caller sees other statuses and decides (409 "printer busy" means something to OctoPrint). Headers
(the API key among them) are never part of a message.

Example
-------
>>> client = HttpClient("octoprint://octopi.local", "octopi.local", 80, tls=False, headers={"X-Api-Key": key})
>>> status, body = client.request("GET", "/api/version")
>>> body["server"]
'1.11.8'
"""

from __future__ import annotations

import http.client
import json
import socket
import ssl
import uuid
from typing import Any

from freeshell_fab.errors import PrinterError

TIMEOUT_S = 10.0
UPLOAD_TIMEOUT_S = 120.0


class HttpClient:
    """JSON requests to one server; ``label`` names it in errors (never a credential)."""

    def __init__(self, label: str, host: str, port: int, tls: bool, headers: dict[str, str],
                 timeout_s: float = TIMEOUT_S):
        self.label, self.host, self.port, self.tls = label, host, port, tls
        self.headers, self.timeout_s = headers, timeout_s

    def request(self, method: str, path: str, json_body: Any = None, form: dict[str, str] | None = None,
                file: tuple[str, bytes] | None = None, timeout_s: float | None = None) -> tuple[int, Any]:
        """Send one request; return (HTTP status, parsed JSON body or the text, None when empty).

        ``json_body`` is sent as JSON; ``form`` and ``file`` (field ``file``: name, bytes) as
        multipart/form-data. Raises PrinterError for a transport failure or HTTP 401/403."""
        headers = dict(self.headers)
        body = None
        if json_body is not None:
            body = json.dumps(json_body).encode()
            headers["Content-Type"] = "application/json"
        elif form is not None or file is not None:
            body, headers["Content-Type"] = multipart(form or {}, file)
        timeout = timeout_s or self.timeout_s
        connection = (http.client.HTTPSConnection(self.host, self.port, timeout=timeout) if self.tls
                      else http.client.HTTPConnection(self.host, self.port, timeout=timeout))
        try:
            connection.request(method, path, body=body, headers=headers)
            reply = connection.getresponse()
            status, raw = reply.status, reply.read()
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
        if status in (401, 403):
            raise PrinterError(f"{self.label}: the API key was refused (HTTP {status}); check --api-key")
        return status, _decode(raw)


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


def _decode(raw: bytes) -> Any:
    if not raw:
        return None
    try:
        return json.loads(raw)
    except ValueError:
        return raw.decode("utf-8", errors="replace")
