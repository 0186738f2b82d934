"""A mock Bambu Lab printer in LAN mode, made of real servers on 127.0.0.1.

- an implicit-TLS FTPS server (``pyftpdlib`` + ``pyOpenSSL``): user ``bblp``, password the
  access code, files land in :attr:`MockBambu.sd_dir` (the "SD card");
- an MQTT broker over TLS (``amqtt``) that takes user ``bblp`` with the access code only;
- the printer itself, an MQTT client of that broker (``paho-mqtt``): it answers ``pushall``
  with a report, ``project_file`` with ``result`` (after checking that the archive is on the
  card and holds the plate's G-code), then reports ``PREPARE``, ``RUNNING`` with ``mc_percent``,
  ``mc_remaining_time``, ``layer_num`` / ``total_layer_num`` (the G-code's layer changes), and
  ``FINISH``; ``stop`` cancels (back to ``IDLE``).

Both servers use one self-signed certificate made at start with ``cryptography`` (its CN is the
serial, as on the real printers). Faults: ``sd_full`` (STOR answers 552), ``fail_at`` (percent
at which the print fails with ``print_error``), ``busy`` (already printing another job),
``signed_only`` (refuses unsigned commands, as 2025 firmware without Developer Mode does: the
refusal's wording here is modelled, not captured from a printer). What is not modelled: the AMS,
camera, HMS messages, P1-style partial reports, and the real printers' TLS session-reuse demand.

Example
-------
$ python -m freeshell_fab.hardware_mocks.bambu --serial 00M09A350100123 --access-code 12345678
bambu://127.0.0.1?serial=00M09A350100123&mqtt_port=41883&ftp_port=40990 (access code from --access-code); Ctrl-C stops it
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import ipaddress
import json
import logging
import re
import socket
import ssl
import tempfile
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

PRINT_ERROR = 0x0300_4001  # the code a failed print reports (the mock's choice)
REPORT_S = 0.2


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def self_signed(folder: Path, common_name: str) -> tuple[Path, Path]:
    """A self-signed EC certificate for ``common_name`` (and 127.0.0.1); returns (cert, key) paths."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(days=1))
            .not_valid_after(now + datetime.timedelta(days=30))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName(common_name),
                                                        x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = folder / "printer.crt", folder / "printer.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


@dataclass
class MockBambu:
    """The mock printer; :meth:`start` serves it, :meth:`stop` ends it. ``requests`` records every
    MQTT request the printer received (parsed JSON), ``uploads`` every file stored over FTPS."""

    serial: str = "00M09A350100123"
    access_code: str = "12345678"
    print_seconds: float = 2.0
    fail_at: float | None = None
    sd_full: bool = False
    busy: bool = False
    signed_only: bool = False
    ftp_port: int = 0
    mqtt_port: int = 0
    sd_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="bambu-sd-")))
    requests: list[dict] = field(default_factory=list)
    uploads: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        """The destination for ``--port`` (the access code goes to ``--access-code``)."""
        return f"bambu://127.0.0.1?serial={self.serial}&mqtt_port={self.mqtt_port}&ftp_port={self.ftp_port}"

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> "MockBambu":
        self.ftp_port = self.ftp_port or free_port()
        self.mqtt_port = self.mqtt_port or free_port()
        self._tls_dir = Path(tempfile.mkdtemp(prefix="bambu-tls-"))
        self.cert, self.key = self_signed(self._tls_dir, self.serial)
        self.state = {"gcode_state": "RUNNING" if self.busy else "IDLE", "mc_percent": 37 if self.busy else 0,
                      "mc_remaining_time": 42 if self.busy else 0, "layer_num": 0, "total_layer_num": 0,
                      "print_error": 0, "subtask_name": "someone-elses-job" if self.busy else "",
                      "gcode_file": "", "sdcard": True}
        self._lock = threading.Lock()
        self._job: threading.Thread | None = None
        self._cancel = threading.Event()
        self._start_ftps()
        self._start_broker()
        self._start_printer()
        return self

    def stop(self) -> None:
        self._cancel.set()
        if getattr(self, "_printer", None) is not None:
            self._printer.loop_stop()
            self._printer.disconnect()
        if getattr(self, "_ftp", None) is not None:
            self._ftp.close_all()
        if getattr(self, "_loop", None) is not None:
            asyncio.run_coroutine_threadsafe(self._broker.shutdown(), self._loop).result(10)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._broker_thread.join(10)

    def __enter__(self) -> "MockBambu":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- FTPS ---------------------------------------------------------------------------------

    def _start_ftps(self) -> None:
        from pyftpdlib.authorizers import DummyAuthorizer
        from pyftpdlib.handlers import TLS_FTPHandler
        from pyftpdlib.ioloop import IOLoop
        from pyftpdlib.servers import ThreadedFTPServer

        mock = self

        class ImplicitTLSHandler(TLS_FTPHandler):
            """TLS from the first byte (port 990 style): the greeting follows the handshake."""

            certfile, keyfile = str(self.cert), str(self.key)

            def handle(self):
                self.secure_connection(self.ssl_context)

            def handle_ssl_established(self):
                TLS_FTPHandler.handle(self)

            def ftp_STOR(self, file, mode="w"):
                if mock.sd_full:
                    self.respond("552 Requested file action aborted: SD card full.")
                    return None
                return super().ftp_STOR(file, mode)

            def on_file_received(self, file):
                mock.uploads.append(Path(file).name)

        authorizer = DummyAuthorizer()
        authorizer.add_user("bblp", self.access_code, str(self.sd_dir), perm="elradfmwMT")
        ImplicitTLSHandler.authorizer = authorizer
        ImplicitTLSHandler.passive_ports = None
        logging.getLogger("pyftpdlib").setLevel(logging.WARNING)
        # its own IOLoop: pyftpdlib's default is one per process, shared by every mock printer
        self._ftp = ThreadedFTPServer(("127.0.0.1", self.ftp_port), ImplicitTLSHandler, ioloop=IOLoop())
        threading.Thread(target=self._ftp.serve_forever, kwargs={"timeout": 0.2, "handle_exit": False},
                         daemon=True, name="bambu-ftps").start()

    # --- MQTT broker --------------------------------------------------------------------------

    def _start_broker(self) -> None:
        from amqtt.broker import Broker

        config = {
            "listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{self.mqtt_port}", "ssl": True,
                                      "certfile": str(self.cert), "keyfile": str(self.key)}},
            "plugins": {"freeshell_fab.hardware_mocks.bambu.AccessCodeAuth": {"access_code": self.access_code}},
        }
        for name in ("amqtt", "transitions"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
        self._loop = asyncio.new_event_loop()
        started = threading.Event()
        failure: list[BaseException] = []

        def serve() -> None:
            asyncio.set_event_loop(self._loop)
            try:
                self._broker = Broker(config, loop=self._loop)
                self._loop.run_until_complete(self._broker.start())
            except BaseException as error:  # reported to start() below
                failure.append(error)
                started.set()
                return
            started.set()
            self._loop.run_forever()

        self._broker_thread = threading.Thread(target=serve, daemon=True, name="bambu-mqtt")
        self._broker_thread.start()
        started.wait(30)
        if failure:
            raise RuntimeError(f"MQTT broker did not start: {failure[0]!r}")

    # --- the printer --------------------------------------------------------------------------

    def _start_printer(self) -> None:
        import paho.mqtt.client as mqtt

        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"printer-{self.serial}", protocol=mqtt.MQTTv311)
        context = ssl.create_default_context(cafile=str(self.cert))
        client.tls_set_context(context)
        client.username_pw_set("bblp", self.access_code)
        ready = threading.Event()

        def on_connect(client, userdata, flags, reason, properties):
            client.subscribe(f"device/{self.serial}/request", qos=1)

        client.on_connect = on_connect
        client.on_subscribe = lambda *args: ready.set()
        client.on_message = self._on_request
        client.connect("127.0.0.1", self.mqtt_port, keepalive=30)
        client.loop_start()
        self._printer = client
        if not ready.wait(15):
            raise RuntimeError("the mock printer could not subscribe to its request topic")

    def _report(self, extra: dict | None = None) -> None:
        with self._lock:
            body = {"print": {"command": "push_status", "sequence_id": str(int(time.time())), **self.state,
                              **(extra or {})}}
        self._printer.publish(f"device/{self.serial}/report", json.dumps(body))

    def _reply(self, request: dict, result: str, reason: str = "") -> None:
        body = {"print": {**request, "result": result, "reason": reason}}
        self._printer.publish(f"device/{self.serial}/report", json.dumps(body), qos=1)

    def _on_request(self, client, userdata, message) -> None:
        try:
            body = json.loads(message.payload)
        except ValueError:
            return
        self.requests.append(body)
        if "pushing" in body:
            self._report()
            return
        request = body.get("print") or {}
        command = request.get("command")
        if command == "project_file":
            self._project_file(request)
        elif command == "stop":
            self._cancel.set()
            self._reply(request, "success")

    def _project_file(self, request: dict) -> None:
        if self.signed_only:
            self._reply(request, "failed", "mqtt message verify failed: unsigned command (Developer Mode off)")
            return
        if self.state["gcode_state"] in ("PREPARE", "RUNNING", "PAUSE"):
            self._reply(request, "failed", "printer is busy")
            return
        name = str(request.get("url", "")).removeprefix("ftp:///").removeprefix("file:///sdcard/")
        archive = self.sd_dir / name
        try:
            with zipfile.ZipFile(archive) as zipped:
                gcode = zipped.read(request.get("param", ""))
        except (OSError, KeyError, zipfile.BadZipFile):
            self._reply(request, "failed", f"file {name} or {request.get('param')} not found on the SD card")
            return
        layers = len(re.findall(rb"^;\s*(?:LAYER_CHANGE|LAYER:)", gcode, flags=re.MULTILINE))
        self._reply(request, "success")
        self._cancel.clear()
        self._job = threading.Thread(target=self._run_job, args=(request.get("subtask_name", name), name, layers),
                                     daemon=True)
        self._job.start()

    def _run_job(self, subtask: str, name: str, layers: int) -> None:
        with self._lock:
            self.state.update(gcode_state="PREPARE", mc_percent=0, subtask_name=subtask, gcode_file=name,
                              print_error=0, layer_num=0, total_layer_num=layers)
        self._report()
        time.sleep(REPORT_S)
        started = time.monotonic()
        while not self._cancel.is_set():
            percent = min(100.0, 100.0 * (time.monotonic() - started) / self.print_seconds)
            if self.fail_at is not None and percent >= self.fail_at:
                with self._lock:
                    self.state.update(gcode_state="FAILED", print_error=PRINT_ERROR)
                self._report()
                return
            with self._lock:
                self.state.update(gcode_state="RUNNING", mc_percent=int(percent),
                                  mc_remaining_time=int(round((100 - percent) / 100 * self.print_seconds / 60)),
                                  layer_num=int(layers * percent / 100))
            self._report()
            if percent >= 100.0:
                with self._lock:
                    self.state.update(gcode_state="FINISH", mc_percent=100, mc_remaining_time=0)
                self._report()
                return
            time.sleep(REPORT_S)
        with self._lock:
            self.state.update(gcode_state="IDLE", mc_percent=0)
        self._report()


try:  # the broker's access check, loaded by amqtt by its dotted name
    from dataclasses import dataclass as _dataclass

    from amqtt.plugins.base import BaseAuthPlugin

    class AccessCodeAuth(BaseAuthPlugin):
        """Accept user ``bblp`` with the printer's access code, nobody else."""

        @_dataclass
        class Config:
            access_code: str = ""

        async def authenticate(self, *, session) -> bool:
            return session.username == "bblp" and session.password == self.config.access_code
except ImportError:  # amqtt is a test dependency; the module still imports without it
    pass


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Serve a mock Bambu printer (FTPS + MQTT over TLS) on 127.0.0.1.")
    parser.add_argument("--serial", default="00M09A350100123")
    parser.add_argument("--access-code", required=True)
    parser.add_argument("--ftp-port", type=int, default=0, help="default: a free port (a real printer: 990)")
    parser.add_argument("--mqtt-port", type=int, default=0, help="default: a free port (a real printer: 8883)")
    parser.add_argument("--print-seconds", type=float, default=10.0, help="how long a print takes")
    parser.add_argument("--fail-at", type=float, default=None, metavar="PERCENT", help="fail the print at this percent")
    parser.add_argument("--sd-full", action="store_true", help="refuse uploads: SD card full")
    parser.add_argument("--busy", action="store_true", help="start busy with another job")
    parser.add_argument("--signed-only", action="store_true", help="refuse unsigned commands (2025 firmware)")
    args = parser.parse_args(argv)
    mock = MockBambu(serial=args.serial, access_code=args.access_code, print_seconds=args.print_seconds,
                     fail_at=args.fail_at, sd_full=args.sd_full, busy=args.busy, signed_only=args.signed_only,
                     ftp_port=args.ftp_port, mqtt_port=args.mqtt_port).start()
    print(f"{mock.url} (access code from --access-code), SD card {mock.sd_dir}; Ctrl-C stops it", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        mock.stop()


if __name__ == "__main__":
    main()
