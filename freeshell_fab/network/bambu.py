"""Bambu Lab printers in LAN mode: upload the ``.gcode.3mf`` over FTPS, start and follow it over MQTT.

The protocol is not published by Bambu; the field names here follow the community's
documentation (the OpenBambuAPI project: ``mqtt.md``, ``pushing.pushall.md``) and what Bambu
Studio sends:

- FTPS with *implicit* TLS (port 990), user ``bblp``, password the LAN access code; the printer's
  certificate is self-signed (its CN is the serial), so it is not verified. The file goes to the
  SD card root. :class:`ImplicitFTPS` wraps the socket before the greeting (``ftplib`` speaks
  explicit TLS only), uses ``PROT P`` and reuses the control channel's TLS session on data
  channels, which the printers' FTP server requires.
- MQTT over TLS (port 8883), user ``bblp``, the access code: requests go to
  ``device/<serial>/request``, reports come on ``device/<serial>/report``.
  ``{"pushing": {"command": "pushall"}}`` asks for a full report. The print starts with
  ``{"print": {"command": "project_file", "param": "Metadata/plate_<k>.gcode", "url":
  "ftp:///<file>", "subtask_name", "use_ams", "timelapse", "bed_leveling", "flow_cali",
  "vibration_cali", "layer_inspect", "bed_type": "auto", ...}}``; the printer echoes the command
  with ``result`` (and ``reason``). ``bed_leveling`` is spelled as Bambu Studio sends it
  (OpenBambuAPI writes ``bed_levelling``). ``{"print": {"command": "stop"}}`` cancels.
- reports (``print`` object; P1 printers send only what changed, so they are merged):
  ``gcode_state`` IDLE / PREPARE / RUNNING / PAUSE / FINISH / FAILED, ``mc_percent`` (%),
  ``mc_remaining_time`` (min), ``layer_num``, ``total_layer_num``, ``print_error``,
  ``subtask_name``, ``sdcard``.

Firmware from 2025 on can refuse unsigned LAN commands ("authorization control"): third-party
clients then need the printer's Developer Mode (LAN only mode + Developer Mode on its screen).
A refused command says so.

MQTT is ``paho-mqtt`` (the ``network`` extra): a maintained, threaded client with TLS and MQTT
3.1.1; its network loop keeps the session alive while we poll. FTPS is the standard library.

Example
-------
Making the client connects to nothing (``check`` opens the MQTT session); a report, merged into
``printer.report``, becomes the progress bar's status (``mc_remaining_time`` min -> ``eta_s`` s):

>>> from freeshell_fab.network.destination import parse_destination
>>> printer = Bambu(parse_destination("bambu://192.168.1.40?serial=00M09A350100123", access_code="12345678"))
>>> printer.label, printer.serial, printer.suffixes
('bambu://192.168.1.40?serial=00M09A350100123', '00M09A350100123', ('.gcode.3mf',))
>>> printer.report = {"gcode_state": "RUNNING", "mc_percent": 42, "mc_remaining_time": 95,
...                   "layer_num": 5, "total_layer_num": 18}
>>> printer.poll()
SendStatus(state='RUNNING', percent=42.0, eta_s=5700.0, layer=5, layers=18, plate=1, plates=1, lines_done=None, lines_total=None, temperatures={})
"""

from __future__ import annotations

import ftplib
import io
import json
import socket
import ssl
import threading
import time

from freeshell_fab.errors import PrinterError
from freeshell_fab.network.destination import Destination
from freeshell_fab.network.remote import START_GRACE_S, RemotePrinter
from freeshell_fab.printers import BedSize, PrintFile, SendStatus

USER = "bblp"
TIMEOUT_S = 10.0
DEVELOPER_MODE_HINT = ("firmware from 2025 on may refuse unsigned LAN commands: turn on LAN only mode and "
                       "Developer Mode on the printer's screen")
_RUNNING = ("PREPARE", "RUNNING", "PAUSE", "SLICING")


def tls_context() -> ssl.SSLContext:
    """TLS without certificate verification: the printer's certificate is self-signed (or signed
    by Bambu's own CA, with the serial as its name, not the address)."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    return context


class ImplicitFTPS(ftplib.FTP_TLS):
    """``ftplib.FTP_TLS`` for implicit TLS: the control socket is wrapped at connect, before the
    220 greeting; data channels reuse the control channel's TLS session."""

    def connect(self, host: str = "", port: int = 0, timeout: float = -999, source_address=None) -> str:
        if host:
            self.host = host
        if port > 0:
            self.port = port
        if timeout != -999:
            self.timeout = timeout
        self.sock = socket.create_connection((self.host, self.port), self.timeout, source_address=source_address)
        self.af = self.sock.family
        self.sock = self.context.wrap_socket(self.sock, server_hostname=self.host)
        self.file = self.sock.makefile("r", encoding=self.encoding)
        self.welcome = self.getresp()
        return self.welcome

    def ntransfercmd(self, cmd: str, rest=None):
        conn, size = ftplib.FTP.ntransfercmd(self, cmd, rest)
        if self._prot_p:
            conn = self.context.wrap_socket(conn, server_hostname=self.host, session=self.sock.session)
        return conn, size


class Bambu(RemotePrinter):
    """One Bambu printer in LAN mode."""

    suffixes = (".gcode.3mf",)

    def __init__(self, destination: Destination):
        self.destination = destination
        self.label = destination.label
        self.serial = destination.options["serial"]
        self.code = destination.secret.get_secret_value() if destination.secret else ""
        self.report: dict = {}  # the merged ``print`` object of the reports
        self.replies: dict[str, dict] = {}  # sequence_id -> the printer's answer to our command
        self.updated = threading.Condition()
        self.client = None
        self.subtask: str | None = None
        self._sequence = int(time.time()) % 100000
        self._started_at = 0.0
        self._seen_running = False  # a report since the start showed our job running
        self._seen_at_poll = False
        self._error_at_poll = 0

    # --- RemotePrinter ---------------------------------------------------------------------

    def check(self, bed: BedSize | None) -> str:
        self._connect()
        report = self._fresh_report()
        state = report.get("gcode_state", "IDLE")
        if state in _RUNNING:
            name = report.get("subtask_name") or report.get("gcode_file") or "a job"
            raise PrinterError(f"{self.label}: printer busy: {state} {name} ({report.get('mc_percent', 0)} % done)")
        if report.get("sdcard") is False:
            raise PrinterError(f"{self.label}: printer error: no SD card in the printer (LAN printing stores the file on it)")
        return f"Bambu {self.serial}: {state}, SD card in"

    def start(self, plate: PrintFile, data: bytes) -> str:
        name = plate.path.name
        self._upload(name, data)
        self.subtask = name.removesuffix(".gcode.3mf")
        sequence = self._publish({"print": {
            "command": "project_file", "param": f"Metadata/plate_{plate.index}.gcode",
            "url": f"ftp:///{name}", "file": name, "subtask_name": self.subtask,
            "project_id": "0", "profile_id": "0", "task_id": "0", "subtask_id": "0", "bed_type": "auto",
            "use_ams": self.destination.flag("use_ams"), "timelapse": self.destination.flag("timelapse"),
            "bed_leveling": self.destination.flag("bed_leveling"), "flow_cali": self.destination.flag("flow_cali"),
            "vibration_cali": self.destination.flag("vibration_cali"),
            "layer_inspect": self.destination.flag("layer_inspect"),
        }})
        self._started_at = time.monotonic()
        reply = self._wait(lambda: self.replies.get(sequence), TIMEOUT_S)
        if reply is None:
            raise PrinterError(f"{self.label}: the printer did not answer the print command within {TIMEOUT_S:g} s; "
                               f"{DEVELOPER_MODE_HINT}")
        if str(reply.get("result", "")).lower() != "success":
            reason = reply.get("reason") or reply.get("err_code") or reply.get("result")
            raise PrinterError(f"{self.label}: the printer refused the print command ({reason}); {DEVELOPER_MODE_HINT}")
        return name

    def poll(self) -> SendStatus:
        with self.updated:  # one view: the report and whether it has shown our job running
            report = dict(self.report)
            self._seen_at_poll = self._seen_running
        minutes = report.get("mc_remaining_time")
        self._error_at_poll = int(report.get("print_error") or 0)
        return SendStatus(state=report.get("gcode_state", "?"), percent=float(report.get("mc_percent") or 0),
                            eta_s=60.0 * minutes if minutes is not None else None,
                            layer=report.get("layer_num"), layers=report.get("total_layer_num") or None)

    def outcome(self, status: SendStatus) -> str | None:
        seen = self._seen_at_poll  # of the same report as status: a newer one may have come since
        if status.state in _RUNNING and (seen or time.monotonic() - self._started_at <= START_GRACE_S):
            return None
        if seen and status.state == "FINISH":
            return "completed"
        if seen and status.state == "FAILED":
            error = self._error_at_poll
            return f"printer error: the print failed (print_error {error:#010x})" if error else "printer error: the print failed"
        if seen and status.state == "IDLE":
            return "cancelled"
        if time.monotonic() - self._started_at > START_GRACE_S:
            return f"the printer accepted the print command but did not start it (state {status.state})"
        return None

    def cancel(self) -> None:
        self._publish({"print": {"command": "stop", "param": ""}})

    def close(self) -> None:
        if self.client is not None:
            self.client.loop_stop()
            self.client.disconnect()
            self.client = None

    # --- FTPS -------------------------------------------------------------------------------

    def _upload(self, name: str, data: bytes) -> None:
        ftp = ImplicitFTPS(context=tls_context(), timeout=TIMEOUT_S)
        port = int(self.destination.options["ftp_port"])
        try:
            ftp.connect(self.destination.host, port)
            ftp.login(USER, self.code)
            ftp.prot_p()
            ftp.storbinary(f"STOR {name}", io.BytesIO(data))
        except ftplib.error_perm as error:
            text = str(error)
            if text.startswith("530"):
                raise PrinterError(f"{self.label}: the access code was refused by the FTPS server (530)") from None
            if text.startswith(("552", "452")):
                raise PrinterError(f"{self.label}: printer error: the SD card is full ({text[:3]}); "
                                   "delete old files on the printer") from None
            raise PrinterError(f"{self.label}: FTPS upload of {name} refused ({text})") from None
        except ConnectionRefusedError:
            raise PrinterError(f"{self.label}: FTPS connection refused on port {port} (LAN mode on?)") from None
        except (socket.timeout, TimeoutError):
            raise PrinterError(f"{self.label}: FTPS: no answer within {TIMEOUT_S:g} s (timeout)") from None
        except (OSError, ftplib.Error, EOFError) as error:
            raise PrinterError(f"{self.label}: FTPS upload of {name} failed ({error or type(error).__name__})") from None
        finally:
            try:
                ftp.quit()
            except (OSError, ftplib.Error, EOFError, AttributeError):
                ftp.close()

    # --- MQTT -------------------------------------------------------------------------------

    def _connect(self) -> None:
        try:
            import paho.mqtt.client as mqtt
        except ImportError:
            raise PrinterError(f"{self.label}: Bambu printers need the MQTT client: "
                               "pip install 'freeshell-fab[network]' (paho-mqtt)") from None
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"freeshell-{self._sequence}",
                             protocol=mqtt.MQTTv311)
        client.tls_set_context(tls_context())
        client.username_pw_set(USER, self.code)
        connected: dict = {}

        def on_connect(client, userdata, flags, reason, properties) -> None:
            with self.updated:
                connected["reason"] = reason
                self.updated.notify_all()
            if not reason.is_failure:
                client.subscribe(f"device/{self.serial}/report")

        client.on_connect = on_connect
        client.on_message = self._on_message
        try:
            client.connect(self.destination.host, self.destination.port, keepalive=30)
        except ConnectionRefusedError:
            raise PrinterError(f"{self.label}: MQTT connection refused on port {self.destination.port} (LAN mode on?)") from None
        except (socket.timeout, TimeoutError):
            raise PrinterError(f"{self.label}: MQTT: no answer within {TIMEOUT_S:g} s (timeout)") from None
        except ssl.SSLError as error:
            raise PrinterError(f"{self.label}: MQTT TLS failed ({error.reason or error})") from None
        except OSError as error:
            raise PrinterError(f"{self.label}: cannot reach the printer ({error.strerror or error})") from None
        self.client = client
        client.loop_start()
        reason = self._wait(lambda: connected.get("reason"), TIMEOUT_S)
        if reason is None:
            raise PrinterError(f"{self.label}: MQTT: no CONNACK within {TIMEOUT_S:g} s (timeout)")
        if reason.is_failure:
            if reason.value in (4, 5, 134, 135):  # bad user name or password / not authorized
                raise PrinterError(f"{self.label}: the access code was refused (MQTT: {reason}); check --access-code")
            raise PrinterError(f"{self.label}: MQTT connection refused ({reason})")

    def _on_message(self, client, userdata, message) -> None:
        try:
            body = json.loads(message.payload)
        except ValueError:
            return
        section = body.get("print") if isinstance(body, dict) else None
        if not isinstance(section, dict):
            return
        with self.updated:
            command = section.get("command")
            if command in (None, "push_status"):
                self.report.update(section)  # P1 printers report only what changed
                if self._started_at and self.report.get("gcode_state") in _RUNNING \
                        and self.report.get("subtask_name") == self.subtask:
                    self._seen_running = True  # also between two polls: a job may fail before the next one
            elif "result" in section:
                self.replies[str(section.get("sequence_id"))] = section
            self.updated.notify_all()

    def _publish(self, payload: dict) -> str:
        self._sequence += 1
        sequence = str(self._sequence)
        next(iter(payload.values()))["sequence_id"] = sequence
        info = self.client.publish(f"device/{self.serial}/request", json.dumps(payload), qos=1)
        info.wait_for_publish(TIMEOUT_S)
        return sequence

    def _fresh_report(self) -> dict:
        with self.updated:
            self.report.clear()
        self._publish({"pushing": {"command": "pushall", "version": 1, "push_target": 1}})
        report = self._wait(lambda: dict(self.report) if "gcode_state" in self.report else None, TIMEOUT_S)
        if report is None:
            raise PrinterError(f"{self.label}: no status report on device/{self.serial}/report within "
                               f"{TIMEOUT_S:g} s; is the serial right?")
        return report

    def _wait(self, ready, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        with self.updated:
            while (value := ready()) is None and time.monotonic() < deadline:
                self.updated.wait(max(deadline - time.monotonic(), 0.0))
            return value
