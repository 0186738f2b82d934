"""The streamer against the simulated Marlin: every line executed exactly once and in order under
injected faults, recovery and its limits, pause/resume/cancel/stop, resume after a failure, the
log, and the ``send`` command. Everything runs on the mock's simulated clock."""

from __future__ import annotations

import random
import re

import pytest
from freeshell_fab.hardware_mocks.faults import RECOVERABLE
from freeshell_fab.hardware_mocks.marlin import device_for, forget

from freeshell_fab.errors import DestinationError, PrinterError
from freeshell_fab.printer import StreamControl, load_job, stream_gcode

_counter = iter(range(1_000_000))


def make_job(n: int, seed: int = 0) -> list[str]:
    """A print-like job: heat, home, then ``n`` short extruding moves in layers."""
    rng = random.Random(seed)
    lines = ["; test job", "M140 S60", "M104 S200", "G28", "M190 S60", "M109 S200", "G90", "M82", "G92 E0"]
    e = 0.0
    for i in range(n):
        if i % 1000 == 0:
            lines += [";LAYER_CHANGE", f";Z:{0.2 * (i // 1000 + 1):.1f}", f"G1 Z{0.2 * (i // 1000 + 1):.1f} F600"]
        e += 0.02
        lines.append(f"G1 X{100 + rng.uniform(-1, 1):.3f} Y{100 + rng.uniform(-1, 1):.3f} E{e:.4f} F3000")
    return lines


def port_for(query: str = "") -> str:
    return f"mock://?name=t{next(_counter)}&{query}"


def executed(port: str) -> list[str]:
    """The numbered file commands the printer ran, in order (file commands are N1..N<len>; the
    handshake's ``M110 N<first - 1>`` only sets the printer's counter)."""
    return [text for n, text in device_for(port).journal if n is not None and n >= 1 and not text.startswith("M110")]


@pytest.fixture(scope="module")
def job_100k():
    lines = make_job(100_000)
    return lines, load_job(lines).commands


@pytest.mark.parametrize("query", [
    "style=1.1", "style=2.0", "style=1.1&advanced_ok=1", "style=2.0&advanced_ok=1",
], ids=["pingpong-1.1", "pingpong-2.0", "windowed-1.1", "windowed-2.0"])
def test_100k_lines_with_2_percent_faults_of_every_kind_run_exactly_once_in_order(job_100k, query):
    lines, commands = job_100k
    port = port_for(f"{query}&faults=0.02&seed={len(query)}")
    report = stream_gcode(lines, port)
    assert executed(port) == commands
    counts = device_for(port).faults.counts
    assert all(counts[kind] > 200 for kind in RECOVERABLE), counts
    assert report.completed and report.lines_acked == report.lines_total == len(commands)
    assert report.resends > 0
    if "advanced_ok" not in query:
        # a lost ok or line in ping-pong is noticed when its answer is overdue: a probe, not a timeout
        assert report.probes > 200 and report.timeouts < 5
    assert report.flow_control.startswith("windowed" if "advanced_ok" in query else "ping-pong")
    # learnt from the barrier after a refused line in ping-pong; windowed, ADVANCED_OK says it all
    assert report.resend_sends_ok is (None if "advanced_ok" in query else "1.1" in query)
    forget(port.split("name=")[1].split("&")[0])


@pytest.mark.parametrize("windowed", [False, True], ids=["pingpong", "windowed"])
@pytest.mark.parametrize("kind", RECOVERABLE)
def test_each_fault_kind_by_itself(kind, windowed):
    lines = make_job(1500, seed=3)
    port = port_for(f"faults=0.05&kinds={kind}&seed=11&advanced_ok={int(windowed)}")
    report = stream_gcode(lines, port)
    assert executed(port) == load_job(lines).commands
    assert device_for(port).faults.counts[kind] > 30
    assert report.completed


def test_stale_duplicate_requests_with_duplicate_drop_and_wait_messages():
    lines = make_job(3000, seed=4)
    port = port_for("faults=0.03&kinds=corrupt,drop_line,drop_ok&drop_duplicate=1&style=2.0&wait=1&advanced_ok=1&seed=2")
    report = stream_gcode(lines, port)
    assert executed(port) == load_job(lines).commands and report.completed


@pytest.mark.parametrize("kind", ["disconnect", "reset"])
@pytest.mark.parametrize("windowed", [False, True], ids=["pingpong", "windowed"])
def test_disconnect_or_reset_mid_job_then_resume_completes_with_nothing_repeated(kind, windowed, tmp_path):
    lines = make_job(4000, seed=5)
    path = tmp_path / "job.gcode"
    path.write_text("\n".join(lines) + "\n")
    job = load_job(path)
    port = port_for(f"fault_at=2500:{kind}&advanced_ok={int(windowed)}")
    with pytest.raises(PrinterError) as caught:
        stream_gcode(path, port)
    message = str(caught.value)
    report = caught.value.report
    assert ("connection" in message) if kind == "disconnect" else ("reset itself" in message)
    assert "\n" not in message and f"of {path}" in message
    resume = report.stopped_at_line
    assert message.endswith(f"continue with --resume-from-line {resume}")
    assert resume <= job.file_lines[2500 - 1]  # nothing from the fault on was acknowledged
    done = executed(port)
    assert done == job.commands[: len(done)]  # a clean prefix, in order
    first = job.index_of_file_line(resume)  # 0-based index of the first command to resend
    if kind == "disconnect" and windowed:
        # A pulled cable takes the oks on their way with it: the lines after the last one
        # acknowledged may have run, and the message names them (here some did).
        named = re.search(r"lines N(\d+)\.\.N(\d+) had been sent and may have run: check the print", message)
        assert named and int(named.group(1)) == first + 1 <= len(done) <= int(named.group(2))
    else:
        assert first == len(done)  # resumes exactly after the last executed line
    second = stream_gcode(path, port, resume_from_line=resume)
    assert second.completed and second.lines_total == len(job) - first
    assert executed(port) == job.commands[:len(done)] + job.commands[first:]  # nothing else repeated
    assert any(t == "M109 S200" for n, t in device_for(port).journal[-second.lines_total - 40:] if n is None)


def test_printer_that_goes_silent_stops_the_job_with_a_resume_line():
    lines = make_job(500)
    port = port_for("fault_at=300:silent&silent=1000")
    with pytest.raises(PrinterError, match=r"stopped answering \(5 timeouts of 10 s\) at line \d+ .*--resume-from-line \d+$"):
        stream_gcode(lines, port)


def test_no_answer_at_the_handshake():
    with pytest.raises(PrinterError, match=r"no answer from the printer \(no 'start', no ok to M110"):
        stream_gcode(["G28"], port_for("start=0&fault_at=0:silent&silent=1000"))


def test_long_commands_without_busy_messages_do_not_time_out():
    port = port_for("busy=0")
    lines = ["G28", "G29", "G4 S30", "M109 S210", "G1 X200 Y200 F300", "M400", "G1 X10 F6000"]
    report = stream_gcode(lines, port)
    assert report.timeouts == 0 and executed(port) == lines
    assert report.seconds > 8 + 40 + 30 + 60  # homing, probing, dwell, heating on the simulated clock


def test_fatal_printer_error_stops_the_job():
    lines = ["G28", "G1 X10", "M112", "G1 X20"]
    port = port_for()
    with pytest.raises(PrinterError, match=r"reported 'Error:Printer halted. kill\(\) called!' at line 3 .*resume-from-line 3"):
        stream_gcode(lines, port)


def test_warnings_do_not_stop_the_job():
    port = port_for("bed=200x200x200")
    report = stream_gcode(["G1 X250 F6000", "G1 X10 E5", "G999"], port)
    assert report.completed and report.errors == 3
    assert report.warnings == ["Error:Move out of range: X250.00", "echo: cold extrusion prevented",
                               'echo:Unknown command: "G999"']


def test_temperatures_by_autoreport_or_m105_polling():
    lines = make_job(2000)
    auto = port_for()
    report = stream_gcode(lines, auto)
    assert report.temperatures["T"] == (200.0, 200.0)
    assert ("M155 S2" in [t for n, t in device_for(auto).journal if n is None])
    polled = port_for("caps=AUTOREPORT_TEMP:0")
    report = stream_gcode(lines, polled)
    polls = [t for n, t in device_for(polled).journal if n is None and t == "M105"]
    assert report.temperatures["B"] == (60.0, 60.0) and len(polls) > 10
    assert executed(polled) == load_job(lines).commands


def test_progress_reports_lines_layers_eta_and_temperatures():
    lines = make_job(5000)
    seen = []
    stream_gcode(lines, port_for("advanced_ok=1"), progress=seen.append)
    done = [s.lines_done for s in seen]
    assert done == sorted(done) and seen[-1].percent == 100.0 and seen[-1].state == "done"
    assert seen[-1].layer == seen[-1].layers == 5
    assert any(s.eta_s is not None and s.eta_s > 0 for s in seen)
    assert seen[-1].temperatures["T"] == (200.0, 200.0)


def test_pause_saves_the_position_and_resume_restores_it():
    lines = make_job(2000)
    control = StreamControl()
    port = port_for()
    paused = []

    def on_status(status):
        if status.state == "printing" and status.lines_done > 1000 and not paused:
            control.pause()
        if status.state == "paused":
            paused.append(status)
            if len(paused) == 20:
                control.resume()

    report = stream_gcode(lines, port, progress=on_status, control=control)
    assert report.completed and executed(port) == load_job(lines).commands
    journal = device_for(port).journal
    control_cmds = [t for n, t in journal if n is None]
    i = control_cmds.index("M400")
    assert control_cmds[i:i + 5] == ["M400", "M114", "G91", "G1 Z5 F600", "G90"]
    restore = control_cmds[i + 5:i + 8]
    assert restore[0] == "G90" and restore[1].startswith("G1 X") and restore[2].startswith("G1 Z")
    # The restore moves go back to where the last line before the pause left the head (M114
    # reports 0.01 mm), and the parked lift of 5 mm is undone.
    last_numbered = max(k for k, (n, _) in enumerate(journal) if n is not None and k < journal.index((None, "M400")))
    x, y = (float(w[1:]) for w in journal[last_numbered][1].split()[1:3])
    rx, ry = (float(w[1:]) for w in restore[1].split()[1:3])
    assert rx == pytest.approx(x, abs=0.006) and ry == pytest.approx(y, abs=0.006)
    assert float(restore[2].split()[1][1:]) == pytest.approx(0.2)


def test_cancel_runs_the_safe_end_sequence_and_names_the_resume_line():
    lines = make_job(3000)
    control = StreamControl()
    port = port_for()

    def on_status(status):
        if status.lines_done > 1500:
            control.cancel()

    with pytest.raises(PrinterError, match=r"job cancelled at line \d+ .*--resume-from-line \d+$") as caught:
        stream_gcode(lines, port, progress=on_status, control=control)
    done = executed(port)
    assert done == load_job(lines).commands[: len(done)] and 1500 < len(done) < 3000
    tail = [t for n, t in device_for(port).journal[-7:]]
    assert tail == ["M104 S0", "M140 S0", "M107", "G91", "G1 Z5 F600", "G90", "M84"]
    assert caught.value.report.stopped_at_line == int(load_job(lines).file_lines[len(done)])


def interrupt_after(lines_done: int):
    def on_status(status):
        if status.lines_done > lines_done:
            raise KeyboardInterrupt

    return on_status


def test_ctrl_c_cancels():
    port = port_for()
    with pytest.raises(PrinterError, match=r"job interrupted \(Ctrl-C\) at line \d+"):
        stream_gcode(make_job(3000), port, progress=interrupt_after(100))
    assert [t for n, t in device_for(port).journal][-1] == "M84" and not device_for(port).halted


def test_a_second_ctrl_c_during_the_cancel_sends_m112(monkeypatch):
    from freeshell_fab.printer import protocol

    def impatient(self, text, collect=False):
        raise KeyboardInterrupt  # the user presses Ctrl-C again while the end sequence runs

    monkeypatch.setattr(protocol.Session, "_command", impatient)
    port = port_for()
    with pytest.raises(PrinterError, match="emergency stop: M112 sent"):
        stream_gcode(make_job(3000), port, progress=interrupt_after(100))
    assert device_for(port).halted


def test_emergency_stop_sends_m112():
    control = StreamControl()
    port = port_for()

    def on_status(status):
        if status.lines_done > 50:
            control.emergency_stop()

    with pytest.raises(PrinterError, match="emergency stop: M112 sent, the printer is halted"):
        stream_gcode(make_job(500), port, progress=on_status, control=control)
    assert device_for(port).halted


def test_resume_from_line_restores_heaters_and_modes_first(tmp_path):
    lines = make_job(1000)
    job = load_job(lines)
    port = port_for()
    start_line = int(job.file_lines[600])
    report = stream_gcode(lines, port, resume_from_line=start_line)
    journal = device_for(port).journal
    handshake = next(k for k, (n, t) in enumerate(journal) if t == "M110 N600")
    first_line = journal.index((601, job.commands[600]))
    prelude = [t for n, t in journal[handshake:first_line] if n is None and t not in ("M105", "M115", "M155 S2")]
    assert prelude[:4] == ["M140 S60", "M104 S200", "M190 S60", "M109 S200"] and "G90" in prelude and "M82" in prelude
    assert prelude[-1] == "G1 F3000" and any(p.startswith("G92 E") for p in prelude)
    numbered = [(n, t) for n, t in journal if n is not None and n >= 1 and not t.startswith("M110")]
    assert numbered == list(enumerate(job.commands, 1))[600:]
    assert report.lines_total == len(job) - 600
    with pytest.raises(DestinationError, match="no command at or after that line"):
        stream_gcode(lines, port_for(), resume_from_line=len(lines) + 5)


def test_session_log_is_written_even_when_the_job_fails(tmp_path):
    log = tmp_path / "session.log"
    stream_gcode(["G28", "G1 X5"], port_for(), log_path=log)
    text = log.read_text()
    assert "> N1 G28*" in text and "< ok" in text and "< start" in text
    failing = tmp_path / "failing.log"
    with pytest.raises(PrinterError):
        stream_gcode(make_job(200), port_for("fault_at=100:reset"), log_path=failing)
    assert "< start" in failing.read_text().split("> N100 ")[1]
    assert not list(tmp_path.glob(".*.part"))


def test_send_command(cli, tmp_path):
    path = tmp_path / "job.gcode"
    path.write_text("\n".join(make_job(300)) + "\n")
    port = port_for("advanced_ok=1")
    result = cli("send", path, "--port", port, "--log", tmp_path / "s.log", "--json")
    assert result.exit_code == 0, result.output
    assert '"completed": true' in result.stdout and (tmp_path / "s.log").is_file()
    assert executed(port) == load_job(path).commands


@pytest.mark.parametrize("args, code, message", [
    (["missing.gcode"], 2, "error: {tmp}/missing.gcode: no such G-code file"),
    (["job.gcode", "--port", "mock://?nonsense=1"], 2, "error: cannot open printer port mock://?nonsense=1: mock option nonsense='1': unknown option"),
    (["job.gcode", "--port", "/dev/no-such-printer"], 1, "error: cannot open printer port /dev/no-such-printer:"),
    (["job.gcode", "--baud", "12345"], 2, "error: --baud 12345: not a serial baud rate (use 115200 or 250000)"),
    (["job.gcode", "--plate", "2"], 2, "error: --plate picks the plates of a .gcode.3mf a network printer prints; mock:// streams job.gcode as it is"),
    (["job.gcode", "--resume-from-line", "999"], 2, "error: --resume-from-line 999: {tmp}/job.gcode has no command at or after that line"),
    (["job.gcode", "--resume-from-line", "0"], 2, "error: --resume-from-line 0: line numbers start at 1"),
    (["job.gcode", "--window", "0"], 2, "error: --window 0: must be at least 1"),
    (["job.gcode", "--port", "ftp://printer.local"], 2, "error: cannot open printer port ftp://printer.local: "),
    (["empty.gcode"], 2, "error: {tmp}/empty.gcode: no G-code commands in the file"),
    (["job.gcode", "--port", "mock://?fault_at=5:reset"], 1, "error: the printer reset itself (it printed 'start') and lost its queue and position at line 5 of {tmp}/job.gcode (N5); continue with --resume-from-line 5"),
])
def test_send_errors_are_one_line(cli, tmp_path, args, code, message):
    (tmp_path / "job.gcode").write_text("G28\nG1 X1\nG1 X2\nG1 X3\nG1 X4\nG1 X5\n")
    (tmp_path / "empty.gcode").write_text("; nothing\n\n")
    result = cli("send", *[str(tmp_path / a) if a.endswith(".gcode") else a for a in args])
    assert result.exit_code == code
    lines = result.stderr.strip().splitlines()
    assert lines[-1].startswith(message.format(tmp=tmp_path)), result.stderr
    assert "" not in result.stderr.splitlines(), repr(result.stderr)  # no empty line before it (a bar never drawn)
    assert "Traceback" not in result.output


def test_timeout_during_a_resend_resends_the_right_line():
    # Line 10 is corrupted, then its resend is lost on the wire: the ping-pong host's answer is
    # overdue, and its probe (not a blind resend of some line) finds out that 10 is still
    # missing, long before any timeout.
    lines = make_job(40)
    port = port_for("fault_at=10:corrupt+drop_line")
    report = stream_gcode(lines, port)
    assert executed(port) == load_job(lines).commands
    assert report.resends == 2 and report.timeouts == 0 and report.probes >= 1


def test_endless_resend_loop_aborts_with_the_line():
    port = port_for("fault_at=12:" + "+".join(["corrupt"] * 40))
    with pytest.raises(PrinterError, match=r"resend loop: the printer asked for line N12 26 times in a row at line \d+"):
        stream_gcode(make_job(40), port)


def test_handshake_retries_a_lost_m110_even_while_the_printer_says_wait():
    # "wait" every second must not keep the lost M110's deadline from expiring.
    port = port_for("fault_at=0:drop_line&wait=1")
    report = stream_gcode(["G28", "G1 X5"], port)
    assert report.completed and [t for n, t in device_for(port).journal if n == 0] == ["M110 N0"]


def test_no_single_corrupted_byte_makes_a_probe_acceptable():
    # A probe is numbered two past the last line sent, with a right checksum. (A probe with a
    # deliberately wrong checksum was made valid by a one-bit error in a 6 % fault run.)
    from freeshell_fab.hardware_mocks.marlin import MarlinConfig, MarlinDevice

    from freeshell_fab.printer.framing import frame

    probe = frame(1234 + 2, "M105")
    for i in range(len(probe) - 1):
        for value in range(33, 127):
            if value == probe[i]:
                continue
            device = MarlinDevice(MarlinConfig(start=False))
            device.connect()
            device.last_n = 1234
            device.write(probe[:i] + bytes([value]) + probe[i + 1:])
            assert all(n is None for n, _ in device.journal), (i, chr(value))


@pytest.mark.parametrize("chatter", ["", "&wait=0.1"], ids=["wait-1s", "wait-100ms"])
@pytest.mark.parametrize("windowed", [False, True], ids=["pingpong", "windowed"])
def test_a_printer_that_answers_but_takes_no_line_stops_the_job_then_resume_completes(windowed, chatter, tmp_path):
    # "stuck": the printer keeps printing "wait" (the host's probes get no answer), so replies
    # never stop, yet no line is acknowledged. The job must stop by its timeouts, not hang:
    # "wait" every 100 ms keeps every 0.25 s read busy, which once kept the timeout from firing
    # (the pty hang: temperature reports every 10 ms), leaving only the 100 s stall guard.
    lines = make_job(600, seed=6)
    path = tmp_path / "job.gcode"
    path.write_text("\n".join(lines) + "\n")
    job = load_job(path)
    port = port_for(f"fault_at=400:stuck&advanced_ok={int(windowed)}{chatter}")
    with pytest.raises(PrinterError, match=r"stopped answering \(5 timeouts of 10 s\) at line \d+ ") as caught:
        stream_gcode(path, port)
    message, report = str(caught.value), caught.value.report
    assert device_for(port).faults.counts["stuck"] == 1
    resume = report.stopped_at_line
    assert "\n" not in message and f"of {path}" in message
    assert message.endswith(f"continue with --resume-from-line {resume}")
    assert report.timeouts == 6  # five in a row allowed, the sixth ends the job
    done = executed(port)
    assert len(done) < 400 and done == job.commands[: len(done)]  # nothing from the fault on
    assert int(job.file_lines[len(done)]) == resume
    # Reconnecting resets the board (DTR), which cures it: the rest runs, nothing twice.
    second = stream_gcode(path, port, resume_from_line=resume)
    assert second.completed and second.lines_total == len(job) - len(done)
    assert executed(port) == job.commands


def test_a_printer_that_keeps_answering_with_errors_stops_at_the_stall_guard():
    # "babble": no line gets through, and an error (without Resend:) every second keeps every
    # reply deadline fresh, so no timeout fires: only "no line acknowledged for 2 x 5 timeouts"
    # stops the job, with the line to resume from.
    lines = make_job(300, seed=7)
    port = port_for("fault_at=200:babble")
    with pytest.raises(PrinterError, match=r"no line was acknowledged for 1\d\d s although the printer keeps answering") as caught:
        stream_gcode(lines, port)
    report = caught.value.report
    assert report.timeouts == 0 and report.errors > 50
    done = executed(port)
    assert len(done) < 200 and done == load_job(lines).commands[: len(done)]
    assert "--resume-from-line" in str(caught.value)


@pytest.mark.parametrize("style", ["1.1", "2.0"])
def test_a_counter_that_jumps_past_the_lines_sent_is_resynchronised(style, tmp_path):
    # A peer firmware's counter drifted: it answers line 104 with "Resend: 106" while the last
    # line sent was N104. Ping-pong knows line 104 was refused and 103 ran: M110 N103, resend.
    lines = make_job(300)
    port = port_for(f"fault_at=104:drift&drift=2&style={style}")
    log = tmp_path / "session.log"
    report = stream_gcode(lines, port, log_path=log)
    assert executed(port) == load_job(lines).commands
    assert report.resyncs == 1 and report.completed
    assert (103, "M110 N103") in device_for(port).journal
    text = log.read_text()
    assert "< Resend: 106" in text.split("> N104 ")[1].split("\n> ")[0]  # beyond N104, the last sent


def test_a_counter_jump_with_lines_in_flight_stops_and_names_the_uncertain_lines():
    # Windowed, lines 104.. were in flight when the counter jumped 50 lines ahead: which of the
    # ones before the jump ran the printer cannot say any more. The job stops and says so.
    lines = make_job(300)
    with pytest.raises(PrinterError, match=r"line counter jumped to N15\d, beyond the last line sent \(N10\d\); "
                                           r"lines N\d+\.\.N10\d may or may not have run") as caught:
        stream_gcode(lines, port_for("fault_at=104:drift&drift=50&advanced_ok=1"))
    assert caught.value.report.resume_hint.startswith("--resume-from-line ")


def test_the_handshake_sends_no_out_of_sequence_line(tmp_path):
    # Plain M110, M115, M155 and their oks, as other hosts do: a firmware whose counter follows
    # an out-of-sequence line (the old handshake probed with one) is never thrown off.
    log = tmp_path / "session.log"
    stream_gcode(["G28", "G1 X5"], port_for("style=2.0"), log_path=log)
    handshake = log.read_text().split("> N1 G28")[0]
    sent = [line.split(" > ", 1)[1] for line in handshake.splitlines() if " > " in line]
    assert sent == ["N0 M110 N0*125", "M115", "M155 S2"]


@pytest.mark.parametrize("port, error", [("mock://?nonsense=1", DestinationError), ("/dev/no-such-printer", PrinterError)])
def test_compact_log_says_why_the_port_did_not_open(tmp_path, port, error):
    compact = tmp_path / "printer.log"
    with pytest.raises(error, match=re.escape(f"cannot open printer port {port}: ")):
        stream_gcode(["G28"], port, compact_log_path=compact)
    head = compact.read_text().splitlines()[0]
    assert head.startswith(f"# printer session on {port} at 115200 baud: cannot open printer port {port}: "), head


def test_compact_log_keeps_the_summary_every_error_in_context_and_the_tail(tmp_path):
    lines = make_job(20_000)
    full, compact = tmp_path / "full.log", tmp_path / "printer.log"
    report = stream_gcode(lines, port_for("faults=0.01&kinds=corrupt,drop_ok&seed=4"), log_path=full,
                          compact_log_path=compact)
    text = compact.read_text()
    assert text.startswith("# printer session on mock://") and "completed" in text.splitlines()[0]
    assert f"resends {report.resends}, probes {report.probes}" in text
    errors = [line for line in full.read_text().splitlines() if "< Error:" in line]
    assert len(errors) > 100 and all(line in text for line in errors)  # every error, with its time
    assert text.rstrip().endswith("< ok T:200.00 /200.00 B:60.00 /60.00 @:127 B@:127")  # the tail
    assert compact.stat().st_size < full.stat().st_size / 3
