"""Network printer destinations: the ``--port`` URLs that are not serial ports, and their credentials.

==================================  =========================================================
``octoprint://HOST[:PORT]``         OctoPrint (default port 80); ``octoprint+https://`` for TLS
``moonraker://HOST[:PORT]``         Moonraker in front of Klipper (default port 7125);
                                    ``moonraker+https://`` for TLS
``bambu://HOST?serial=SERIAL``      a Bambu Lab printer in LAN mode: FTPS on 990, MQTT on 8883
                                    (``ftp_port=``, ``mqtt_port=`` change them); print options
                                    ``use_ams``, ``bed_leveling``, ``timelapse``, ``flow_cali``,
                                    ``vibration_cali``, ``layer_inspect`` (``=0`` or ``=1``)
``prusalink://HOST[:PORT]``         a Prusa printer's PrusaLink (default port 80), or Prusa's
                                    PrusaLink on a Raspberry Pi; ``prusalink+https://`` for
                                    TLS; ``print_after=1`` uploads and starts in one request
                                    (default: upload, then start); ``user=`` the digest user
                                    (default ``maker``)
==================================  =========================================================

Credentials never go in the URL (a URL ends up in logs, job.json and shell history): the
OctoPrint / Moonraker / PrusaLink API key comes from ``--api-key`` or ``FREESHELL_OCTOPRINT_API_KEY``
/ ``FREESHELL_MOONRAKER_API_KEY`` / ``FREESHELL_PRUSALINK_API_KEY``, PrusaLink's password (HTTP
digest, instead of a key) from ``--password`` or ``FREESHELL_PRUSALINK_PASSWORD``, the Bambu LAN
access code from ``--access-code`` or ``FREESHELL_BAMBU_ACCESS_CODE``. They are held as
:class:`pydantic.SecretStr` and appear in no message, log or report: :attr:`Destination.label`
is what is shown.

Example
-------
>>> d = parse_destination("bambu://192.168.1.40?serial=00M09A350100123", access_code="12345678")
>>> d.label, d.port, d.options["ftp_port"]
('bambu://192.168.1.40?serial=00M09A350100123', 8883, '990')
"""

from __future__ import annotations

import os
from typing import Literal, Mapping
from urllib.parse import parse_qsl, urlsplit

from pydantic import BaseModel, SecretStr

from freeshell_fab.errors import DestinationError

Kind = Literal["octoprint", "moonraker", "bambu", "prusalink"]

#: scheme -> (kind, TLS, default port)
SCHEMES: dict[str, tuple[Kind, bool, int]] = {
    "octoprint": ("octoprint", False, 80),
    "octoprint+https": ("octoprint", True, 443),
    "moonraker": ("moonraker", False, 7125),
    "moonraker+https": ("moonraker", True, 443),
    "bambu": ("bambu", True, 8883),
    "prusalink": ("prusalink", False, 80),
    "prusalink+https": ("prusalink", True, 443),
}

#: environment variables holding the credential of each kind
CREDENTIAL_ENV = {
    "octoprint": "FREESHELL_OCTOPRINT_API_KEY",
    "moonraker": "FREESHELL_MOONRAKER_API_KEY",
    "bambu": "FREESHELL_BAMBU_ACCESS_CODE",
    "prusalink": "FREESHELL_PRUSALINK_API_KEY",
}
#: PrusaLink's password (HTTP digest), when it has no API key
PASSWORD_ENV = "FREESHELL_PRUSALINK_PASSWORD"

_BAMBU_FLAGS = {"use_ams": "0", "bed_leveling": "1", "timelapse": "0", "flow_cali": "0",
                "vibration_cali": "0", "layer_inspect": "0"}
#: query options each kind accepts, with their defaults
OPTIONS: dict[str, dict[str, str]] = {
    "octoprint": {},
    "moonraker": {},
    "bambu": {"serial": "", "ftp_port": "990", **_BAMBU_FLAGS},
    "prusalink": {"print_after": "0", "user": "maker"},
}
_FLAGS = {*_BAMBU_FLAGS, "print_after"}


class Destination(BaseModel):
    """One network printer: where it is, how to reach it, its credential (never shown):
    ``secret`` the API key or access code, ``password`` PrusaLink's digest password."""

    kind: Kind
    host: str
    port: int
    tls: bool
    options: dict[str, str]
    secret: SecretStr | None = None
    password: SecretStr | None = None

    @property
    def label(self) -> str:
        """The destination as shown to the user, and a URL that parses back to it: scheme, host,
        the port when not the default, the Bambu serial and options that are not the defaults.
        No credential."""
        scheme = next(s for s, (kind, tls, _) in SCHEMES.items() if kind == self.kind and tls == self.tls)
        if self.kind != "bambu":
            query = "&".join(f"{key}={value}" for key, value in self.options.items() if value != OPTIONS[self.kind][key])
            return (f"{scheme}://{self.host}" + (f":{self.port}" if self.port != SCHEMES[scheme][2] else "")
                    + (f"?{query}" if query else ""))
        query = [f"serial={self.options['serial']}"]
        if self.port != SCHEMES[scheme][2]:
            query.append(f"mqtt_port={self.port}")
        query += [f"{key}={value}" for key, value in self.options.items()
                  if key != "serial" and value != OPTIONS["bambu"][key]]
        return f"{scheme}://{self.host}?" + "&".join(query)

    def flag(self, name: str) -> bool:
        """A print option (Bambu's ``use_ams``, ``bed_leveling`` ..., PrusaLink's ``print_after``) as a bool."""
        return self.options[name] == "1"


def is_network_port(port: str) -> bool:
    """True when ``port`` names a network printer (a scheme of :data:`SCHEMES`), False for a
    serial device or pyserial URL (``/dev/ttyACM0``, ``mock://``, ``socket://``)."""
    return port.split("://", 1)[0].lower() in SCHEMES if "://" in port else False


def parse_destination(url: str, api_key: str | None = None, access_code: str | None = None,
                      env: Mapping[str, str] | None = None, password: str | None = None) -> Destination:
    """Parse a network ``--port`` URL and attach its credential.

    ``api_key`` (OctoPrint, Moonraker, PrusaLink), ``access_code`` (Bambu) and ``password``
    (PrusaLink) come from the command line; when None, from ``env`` (default ``os.environ``, see
    :data:`CREDENTIAL_ENV`, :data:`PASSWORD_ENV`). OctoPrint and Bambu need theirs, PrusaLink a
    key or a password; Moonraker's is optional (servers with ``[authorization]`` off take none).
    Raises DestinationError (exit 2) naming the URL part that is wrong.
    """
    env = os.environ if env is None else env
    scheme = url.split("://", 1)[0].lower()
    if scheme not in SCHEMES:
        raise DestinationError(f"--port {url}: not a network printer; use one of "
                               + ", ".join(f"{s}://" for s in SCHEMES))
    kind, tls, default_port = SCHEMES[scheme]
    parts = urlsplit(url)
    if parts.username is not None or parts.password is not None:
        raise DestinationError(f"--port {scheme}://...: put no credential in the URL (it would be shown and "
                               f"logged); use --{'access-code' if kind == 'bambu' else 'api-key'} or {CREDENTIAL_ENV[kind]}")
    if not parts.hostname:
        raise DestinationError(f"--port {url}: no host (e.g. {scheme}://192.168.1.40)")
    try:
        port = parts.port or default_port
    except ValueError:
        raise DestinationError(f"--port {url}: the port is not a number from 1 to 65535") from None
    if kind == "bambu" and parts.port is not None:
        raise DestinationError(f"--port {url}: a Bambu printer has two ports; give them as ?mqtt_port=N&ftp_port=M")
    if parts.path not in ("", "/"):
        raise DestinationError(f"--port {url}: unexpected path {parts.path!r} (the API paths are the client's)")
    options = dict(OPTIONS[kind])
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key == "mqtt_port" and kind == "bambu":
            port = _port_number(url, key, value)
        elif key not in options:
            known = ", ".join([*OPTIONS[kind], *(["mqtt_port"] if kind == "bambu" else [])]) or "none"
            raise DestinationError(f"--port {url}: unknown option {key!r} for {kind} (known: {known})")
        elif key in _FLAGS and value not in ("0", "1"):
            raise DestinationError(f"--port {url}: {key}={value!r} must be 0 or 1")
        else:
            options[key] = value
    if kind == "bambu":
        if not options["serial"]:
            raise DestinationError(f"--port {url}: a Bambu printer needs its serial number: "
                                   f"bambu://{parts.hostname}?serial=SERIAL (on the printer's screen or in Bambu Studio)")
        _port_number(url, "ftp_port", options["ftp_port"])
    secret = access_code if kind == "bambu" else api_key
    secret = secret if secret is not None else env.get(CREDENTIAL_ENV[kind])
    if kind == "prusalink":
        password = password if password is not None else env.get(PASSWORD_ENV)
        if not secret and not password:
            raise DestinationError(f"{url}: no API key or password (printer: Settings > Network > PrusaLink); give "
                                   f"--api-key or --password, or set {CREDENTIAL_ENV[kind]} or {PASSWORD_ENV}")
    elif not secret and kind != "moonraker":
        what = "LAN access code (printer screen: Settings > LAN only)" if kind == "bambu" else "API key (OctoPrint: Settings > API)"
        option = "--access-code" if kind == "bambu" else "--api-key"
        raise DestinationError(f"{url}: no {what}; give {option} or set {CREDENTIAL_ENV[kind]}")
    return Destination(kind=kind, host=parts.hostname, port=port, tls=tls, options=options,
                       secret=SecretStr(secret) if secret else None,
                       password=SecretStr(password) if kind == "prusalink" and password and not secret else None)


def _port_number(url: str, key: str, value: str) -> int:
    if not value.isdigit() or not 0 < int(value) < 65536:
        raise DestinationError(f"--port {url}: {key}={value!r} is not a port number from 1 to 65535")
    return int(value)
