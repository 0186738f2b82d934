"""Unit tests of the streamer's pieces: framing, reply parsing, resend decisions, flow control,
modal state. No printer involved."""

from __future__ import annotations

import pytest

from freeshell_fab.errors import SliceError
from freeshell_fab.printer.framing import checksum, frame, load_job, strip_command
from freeshell_fab.printer.linklog import CONTEXT_LINES, TAIL_LINES, LinkLog
from freeshell_fab.printer.replies import parse_reply, parse_temperatures
from freeshell_fab.printer.resend import ResendJudge, ResendLoop
from freeshell_fab.printer.state import modal_state, resume_prelude
from freeshell_fab.printer.watchdog import Allowance, ReplyTimer, command_seconds
from freeshell_fab.printer.window import AdvancedWindow, PingPong


@pytest.mark.parametrize("payload, expected", [(b"N0 M110 N0", 125), (b"N1 M105", 38), (b"N-1 M110 N-1", 125)])
def test_checksum_matches_the_notes_examples(payload, expected):
    assert checksum(payload) == expected


def test_frame_is_numbered_checksummed_and_newline_terminated():
    assert frame(0, "M110 N0") == b"N0 M110 N0*125\n"
    assert frame(1, "M105") == b"N1 M105*38\n"
    assert frame(-1, "M110 N-1") == b"N-1 M110 N-1*125\n"
    data = frame(12345, "G1 X10.5 Y-3 E0.25 F1800")
    body, _, cs = data.rstrip(b"\n").rpartition(b"*")
    assert int(cs) == checksum(body) and body.startswith(b"N12345 G1 X10.5")


def test_strip_command_removes_comments_blanks_and_existing_frames():
    assert strip_command("G1 X1 ; move") == "G1 X1"
    assert strip_command("   ; only a comment") == ""
    assert strip_command("  \t ") == ""
    assert strip_command("N7 G28*99") == "G28"
    assert strip_command("M117 Hello") == "M117 Hello"


def test_load_job_keeps_file_lines_layers_and_z(tmp_path):
    path = tmp_path / "a.gcode"
    path.write_text("; header\nG28 ; home\n\n;LAYER_CHANGE\n;Z:0.2\nG1 X1 E1\n;LAYER:1\n;Z:0.4\nG1 X2 E2\n")
    job = load_job(path)
    assert job.commands == ["G28", "G1 X1 E1", "G1 X2 E2"]
    assert job.file_lines.tolist() == [2, 6, 9]
    assert job.layers.tolist() == [0, 1, 2]
    assert job.z_mm[1] == pytest.approx(0.2) and job.z_mm[2] == pytest.approx(0.4)
    assert job.index_of_file_line(3) == 1 and job.index_of_file_line(9) == 2


def test_load_job_errors_name_the_file_and_line(tmp_path):
    with pytest.raises(SliceError, match="nope.gcode: cannot read"):
        load_job(tmp_path / "nope.gcode")
    long = tmp_path / "long.gcode"
    long.write_text("G28\nM117 " + "x" * 100 + "\n")
    with pytest.raises(SliceError, match=r"long.gcode:2: command is longer than Marlin's 96-byte"):
        load_job(long)
    accents = tmp_path / "accents.gcode"
    accents.write_text("G28\nM117 Café\n", encoding="utf-8")
    with pytest.raises(SliceError, match=r"accents.gcode:2: non-ASCII"):
        load_job(accents)


@pytest.mark.parametrize("text, line", [("Resend: 12", 12), ("Resend:12", 12), ("resend: N12", 12), ("rs 12", 12),
                                        ("rs N12", 12), ("Resend: N:12", 12)])
def test_every_resend_form_is_understood(text, line):
    reply = parse_reply(text)
    assert reply.kind == "resend" and reply.resend == line


def test_reply_classes():
    ok = parse_reply("ok N12 P15 B3")
    assert (ok.kind, ok.line, ok.planner_free, ok.buffer_free) == ("ok", 12, 15, 3)
    assert parse_reply("ok T:200.0 /210.0 B:60.0 /60.0 @:127 B@:0").temperatures == {"T": (200.0, 210.0), "B": (60.0, 60.0)}
    assert parse_reply("Error:checksum mismatch, Last Line: 11").error_class == "resend"
    assert parse_reply("Error:checksum mismatch, Last Line: 11").last_line == 11
    assert parse_reply("Error:Line Number is not Last Line Number+1, Last Line: 4").error_class == "resend"
    assert parse_reply("Error:No Checksum with line number, Last Line: 4").error_class == "resend"
    assert parse_reply("Error:Printer halted. kill() called!").error_class == "fatal"
    assert parse_reply("Error:Thermal Runaway, system stopped! Heater_ID: 0").error_class == "fatal"
    assert parse_reply("Error:Move out of range: X300.00").error_class == "warning"
    assert parse_reply('echo:Unknown command: "G999"').error_class == "warning"
    assert parse_reply("echo: cold extrusion prevented").error_class == "warning"
    assert parse_reply("echo:busy: processing").kind == "busy"
    assert parse_reply("wait").kind == "wait"
    assert parse_reply("start").kind == "start"
    assert parse_reply(" T:25.00 /0.00 B:24.00 /0.00 @:0 B@:0").kind == "temperature"
    assert parse_reply("X:1.00 Y:2.00 Z:3.00 E:4.00 Count X:80").position == {"X": 1.0, "Y": 2.0, "Z": 3.0, "E": 4.0}
    assert parse_reply("\xff\x13garbage").kind == "other"
    assert parse_temperatures("T:20 B:30") == {"T": (20.0, None), "B": (30.0, None)}


def test_resend_judge_rewinds_ignores_stale_requests_and_resyncs_loops():
    judge = ResendJudge(max_repeats=25, resync_every=8, max_resyncs=3)
    assert judge.judge(7, counter=5, sent_max=10) == "rewind"  # 7 was corrupted (the printer has 6)
    # An answer that names a counter below one the printer named since crossed later lines.
    assert judge.judge(6, counter=6, sent_max=10) == "stale"
    # The same line refused again and again: every eighth time a resynchronisation, then a stop.
    verdicts = [judge.judge(7, counter=6, sent_max=10) for _ in range(24)]
    assert [i + 2 for i, v in enumerate(verdicts) if v == "resync"] == [8, 16, 24]  # request numbers
    with pytest.raises(ResendLoop, match="resend loop: the printer asked for line N7 26 times in a row"):
        judge.judge(7, counter=6, sent_max=10)
    # Once the counter moved past the line, the count starts again.
    judge = ResendJudge(max_repeats=3)
    for _ in range(3):
        judge.judge(4, counter=3, sent_max=9)
    judge.progress(4)
    assert judge.judge(4, counter=3, sent_max=9) == "rewind" and judge.repeats == 1


def test_resend_judge_resyncs_a_counter_beyond_the_lines_sent_a_bounded_number_of_times():
    judge = ResendJudge(max_resyncs=2)
    assert judge.judge(106, counter=103, sent_max=104) == "beyond"
    assert judge.judge(107, counter=103, sent_max=104) == "beyond"  # no progress since
    with pytest.raises(ResendLoop, match=r"asked for line N108, beyond the last line sent \(N104\)"):
        judge.judge(108, counter=103, sent_max=104)
    judge = ResendJudge(max_resyncs=1)
    assert judge.judge(106, counter=103, sent_max=104) == "beyond"
    assert judge.judge(206, counter=180, sent_max=200) == "beyond"  # the counter moved on: a new drift


def test_command_seconds_and_allowance_scale_with_the_commands_in_flight():
    commands = ["G90", "M83", "G1 X100 Y0 F6000", "G1 X100 Y50 F3000", "M109 S210", "G4 P500",
                "G91", "G1 X-10 E1 F600", "G28", "G1 E5 F300"]
    motion, waits = command_seconds(commands)
    assert motion.tolist() == pytest.approx([0, 0, 1.0, 1.0, 0, 0.5, 0, 1.0, 0, 1.0])
    assert waits[4] == 900.0 and waits[8] == 240.0 and waits.sum() == 1140.0
    allowance = Allowance(motion + waits, timeout_s=10.0)
    assert allowance.for_lines(3, 3) == pytest.approx(11.0)  # one move
    assert allowance.for_lines(5, 5) == pytest.approx(10.0 + 2.0 + 900.0)  # heating behind two moves
    assert allowance.for_lines(11, 10) == pytest.approx(10.0 + motion.sum() + waits.sum())  # nothing in flight
    assert allowance.for_command("M400") == 310.0 and allowance.for_command("G1 X5 F60") == pytest.approx(15.0)


def test_reply_timer_learns_the_answer_time_within_its_floor_and_ceiling():
    timer = ReplyTimer(floor_s=0.05)
    assert timer.overdue_s(ceiling_s=10.0) == 0.05  # nothing learnt yet
    for _ in range(50):
        timer.sample(0.2)
    assert timer.overdue_s(ceiling_s=10.0) == pytest.approx(0.2, abs=0.02)
    for _ in range(5):
        timer.sample(2.0)  # the answers slowed down: the timer follows at once
    assert 2.0 < timer.overdue_s(ceiling_s=10.0) < 10.0
    assert timer.overdue_s(ceiling_s=1.0) == 1.0
    assert timer.overdue_s(ceiling_s=100.0, expected_s=30.0) == 45.0  # a long move ahead


def test_session_log_keeps_events_with_context_and_the_tail():
    log = LinkLog()
    for n in range(1, 200):
        log.sent(n, f"N{n} G1 X{n}*0")
        log.received(n, "ok")
    log.received(200, "Error:checksum mismatch, Last Line: 199")
    log.received(200, "Resend: 200")
    for n in range(200, 5000):
        log.sent(n, f"N{n} G1 X{n}*0")
        log.received(n, "ok")
    log.note(5000, "probe")
    text = log.compact(["printer session on mock://"])
    event = log.events[0].lines
    assert len(log.events) == 2 and event[CONTEXT_LINES].endswith("< Error:checksum mismatch, Last Line: 199")
    assert len(event) == 2 * CONTEXT_LINES + 2 and event[-1].endswith("< ok")  # before, both, after
    assert text.startswith("# printer session on mock://\n") and len(text.splitlines()) < TAIL_LINES + 40
    assert text.rstrip().endswith("# probe") and "N4999 G1 X4999" in text and "N100 G1" not in text


def test_ping_pong_allows_one_line_in_flight():
    flow = PingPong()
    assert flow.can_send(0)
    flow.sent(1)
    assert not flow.can_send(1)
    assert flow.ok(parse_reply("ok")) == 1 and flow.can_send(1)
    assert flow.ok(parse_reply("ok")) is None  # a stray ok acknowledges nothing
    flow.sent(2)
    flow.sent(3)
    flow.discard_from(3)
    assert list(flow.pending) == [2]
    assert flow.clear_before(3) == [2] and flow.in_flight == 0


def test_advanced_window_follows_the_printer_snapshots():
    flow = AdvancedWindow(spare_bytes=0)
    assert flow.can_send(0)
    flow.sent(1)
    assert not flow.can_send(1)  # no snapshot yet: one line at a time
    flow.ok(parse_reply("ok N1 P15 B3"))  # idle after a command: BUFSIZE 4
    for n in range(2, 6):
        assert flow.can_send(n - 1)
        flow.sent(n)
    assert not flow.can_send(5)  # 4 lines beyond N1: as many as the queue holds
    flow.ok(parse_reply("ok N3 P15 B1"))  # the printer got 3; 2 of its commands still queued
    assert not flow.can_send(5)  # lines 4, 5 in transit + 2 queued = 4
    flow.ok(parse_reply("ok N5 P15 B3"))
    assert flow.can_send(5) and list(flow.pending) == []
    # By default up to 64 bytes more wait in the printer's serial input behind a full queue.
    spare = AdvancedWindow()
    spare.sent(1, 45)
    spare.ok(parse_reply("ok N1 P15 B3"))
    for n in range(2, 6):
        spare.sent(n, 45)
    assert spare.can_send(5, 45) and not spare.can_send(5, 70)
    spare.sent(6, 45)
    assert spare.can_send(6, 19) and not spare.can_send(6, 20)  # 45 + 19 = 64 bytes waiting at most
    assert AdvancedWindow(limit=4).can_send(0)
    after_resend = AdvancedWindow()
    after_resend.ok(parse_reply("ok N0 P16 B4"), after_resend=True)  # empty queue: B = BUFSIZE
    after_resend.ok(parse_reply("ok N1 P16 B3"))
    assert after_resend.bufsize == 4 and after_resend.queued == 0
    lost_ok = AdvancedWindow()
    lost_ok.sent(1)
    lost_ok.sent(2)
    lost_ok.ok(parse_reply("ok N2 P16 B3"))  # the ok of line 1 was lost: this snapshot covers both
    assert lost_ok.in_flight == 0


def test_modal_state_and_resume_prelude():
    state = modal_state(["M140 S60", "M104 S215", "G90", "M82", "G92 E0", "G1 X1 E2.5 F1800", "G1 X2 E3.0", "M106 S128"])
    assert (state.bed_c, state.hotend_c, state.relative, state.relative_e) == (60.0, 215.0, False, False)
    assert state.e_mm == pytest.approx(3.0) and state.feedrate_mm_min == 1800.0 and state.fan == 128.0
    assert resume_prelude(state) == ["M140 S60", "M104 S215", "M190 S60", "M109 S215", "G90", "M82",
                                     "G92 E3.00000", "M106 S128", "G1 F1800"]
    relative = modal_state(["M83", "G1 E1", "G1 E1"])
    assert relative.relative_e and "G92" not in " ".join(resume_prelude(relative))


def test_link_reads_whole_lines_within_its_timeout_and_never_blocks_on_a_full_printer():
    from freeshell_fab.printer.framing import frame
    from freeshell_fab.printer.link import Link, LinkStalled

    loop = Link("loop://")  # pyserial's loopback: what is written comes back
    loop.write(b"ok\nok N3 P15 B3\npart", timeout_s=1.0)
    assert loop.read_line(1.0) == "ok" and loop.read_line(1.0) == "ok N3 P15 B3"
    assert loop.read_line(0.2) is None  # a cut line is kept until its end arrives
    loop.write(b"ial\n", timeout_s=1.0)
    assert loop.read_line(1.0) == "partial"
    loop.close()
    # A printer that went silent with a full input buffer takes no more bytes: the write gives up.
    stalled = Link("mock://?start=0&fault_at=1:silent&silent=1000")
    with pytest.raises(LinkStalled):
        for n in range(1, 20):
            stalled.write(frame(n, "G1 X10 Y10 E0.5 F3000"), timeout_s=5.0)
    assert stalled.elapsed() >= 5.0


def test_advanced_window_settled_after_a_barrier_sends_at_once():
    flow = AdvancedWindow(spare_bytes=0)
    flow.sent(1)
    flow.ok(parse_reply("ok N1 P15 B3"))
    for n in range(2, 6):
        flow.sent(n)
    assert not flow.can_send(5)
    flow.settle(5)  # an M105's ok T: came after every line's ok: nothing is in the printer
    assert flow.in_flight == 0 and flow.device_line == 5 and flow.queued == 0
    flow.sent(6)
    assert flow.can_send(6)  # the last snapshot no longer holds the window shut
