"""RigDriver: exact bytes on a scripted port, the emulator in-process and over a real pty."""

from __future__ import annotations

import io
import os
import time

import pytest
import serial

from hardware.driver import Ack, RigDriver, RigError, open_port
from hardware.emulator_core import FaultyLink, FirmwareEmulator
from hardware.line_protocol import encode_line
from sandbox.errors import HardwareError, ParameterError

BANNER = b"READY fmrig 3.0.0 proto=3 reset=power therm=0.000*311CAC\n"
HELLO_OK = b"1 OK fmrig 3.0.0 proto=3 imax=2.000 slew=20.000 wdt_ms=250*3AFA36\n"


@pytest.fixture
def make(hw):
    """make(pairs, clock, **driver_kwargs) -> (scripted port, driver on it)."""

    def _make(pairs, clock, **kw):
        port = hw.ScriptedPort(pairs, clock)
        return port, RigDriver(port, clock=clock, **kw)

    return _make


# ---------------------------------------------------------------- exact bytes
def test_banner_hello_enable_set_exact_bytes(make, clock):
    port, drv = make(
        [
            (None, BANNER),
            (b"1 HELLO*078BBE\n", HELLO_OK),
            (b"2 ENABLE*08CDAC\n", b"2 OK*04CBFF\n"),
            (b"3 SETI 0.500*0C69CD\n", b"3 OK 0.000 0.500 90.0 90.0*1A6C24\n"),
            (b"4 SET -0.350 90.0 45.5*165F9C\n", encode_line("4 OK 0.200 -0.350 90.0 45.5")),
            (b"5 ZERO*0629D8\n", encode_line("5 OK 0.000 0.000 90.0 45.5")),
        ],
        clock,
        current_limit_a=3.0,
    )
    banner = drv.wait_banner()
    assert (banner.fw_name, banner.protocol, banner.reset_cause) == ("fmrig", 3, "power")
    info = drv.hello()
    assert (info.fw_version, info.current_limit_a, info.watchdog_s) == ("3.0.0", 2.0, 0.25)
    assert drv.current_limit_a == 2.0  # lowered to the firmware's limit
    drv.enable()
    assert drv.set_current(0.5) == Ack(0.0, 90.0, 90.0, clock(), 0.5)
    ack = drv.set_all(-0.35, (90.0, 45.5))
    assert (ack.current_a, ack.angle2_deg) == (0.2, 45.5)
    assert drv.zero_sent is False
    drv.zero()
    assert drv.zero_sent is True and drv.last_sent == "5 ZERO*0629D8"
    port.assert_done()


def test_status_is_parsed_into_si_values(make, clock):
    reply = encode_line(
        "1 OK i=-0.400 it=-0.500 a1=10.5 a2=170.0 en=1 wdt=0 therm=0.013 flags=6 up=1234"
    )
    port, drv = make([(b"1 STATUS*081795\n", reply)], clock)
    assert drv.status() == {
        "current_a": -0.4,
        "target_current_a": -0.5,
        "angle1_deg": 10.5,
        "angle2_deg": 170.0,
        "enabled": True,
        "watchdog_tripped": False,
        "thermal_tripped": True,
        "thermal_budget_used": 0.013,
        "flags": 6,
        "uptime_s": 1.234,
    }
    port.assert_done()


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda d: d.set_current(2.5), "current_a"),
        (lambda d: d.set_current(float("nan")), "current_a"),
        (lambda d: d.set_angle(3, 10.0), "idx"),
        (lambda d: d.set_angle(1, 181.0), "angle1_deg"),
        (lambda d: d.set_all(0.1, (10.0,)), "angles_deg"),
        (lambda d: d.set_all(0.1, (10.0, -1.0)), "angle2_deg"),
    ],
)
def test_host_limits_raise_before_anything_is_sent(make, clock, call, name):
    port, drv = make([], clock)
    with pytest.raises(ParameterError) as info:
        call(drv)
    assert info.value.name == name
    assert "\n" not in str(info.value)
    assert drv.last_sent == ""
    port.assert_done()


def test_timeout_retries_with_a_new_seq(make, clock):
    port, drv = make(
        [(b"1 PING*064728\n", b""), (b"2 PING*066A6C\n", b"2 OK*04CBFF\n")], clock, retries=1
    )
    drv.ping()
    assert clock() >= 0.2  # the first attempt waited its full timeout
    assert drv.last_sent == "2 PING*066A6C"
    port.assert_done()


def test_late_reply_to_an_old_seq_is_ignored(make, clock):
    port, drv = make(
        [(b"1 PING*064728\n", b""), (b"2 PING*066A6C\n", b"1 OK*04137D\n2 OK*04CBFF\n")], clock
    )
    drv.ping()
    assert drv.stale_replies == 1  # "1 OK" came too late and was not taken for "2 OK"
    port.assert_done()


def test_damaged_line_reply_triggers_an_immediate_retry(make, clock):
    port, drv = make(
        [
            (b"1 PING*064728\n", encode_line("1 ERR 1 BAD_CHECKSUM")),
            (b"2 PING*066A6C\n", b"2 OK*04CBFF\n"),
        ],
        clock,
    )
    drv.ping()
    assert clock() == 0.0  # no timeout was needed
    port.assert_done()


def test_no_reply_raises_after_all_attempts(make, clock):
    port, drv = make(
        [(b"1 PING*064728\n", b""), (b"2 PING*066A6C\n", b""), (b"3 PING*06814F\n", b"")],
        clock,
        retries=2,
    )
    drv.enabled_once = True  # mid-run: the driver's own timeout (before ENABLE: below)
    with pytest.raises(HardwareError, match=r"^no reply to PING from scripted:// after 3 "):
        drv.ping()
    assert clock() == pytest.approx(0.6, abs=0.02)
    port.assert_done()


def test_before_enable_a_reply_is_waited_for_longer(make, clock):
    """Before the first ENABLE nothing is driven: each attempt waits
    PREFLIGHT_REPLY_TIMEOUT_S (0.5 s) where the run's commands wait reply_timeout_s (a
    loaded machine's emulator used to miss HELLO's 3 x 0.05 s: "no reply to HELLO")."""
    from hardware.driver import PREFLIGHT_REPLY_TIMEOUT_S

    assert PREFLIGHT_REPLY_TIMEOUT_S == 0.5
    port, drv = make(
        [(b"1 PING*064728\n", b""), (b"2 PING*066A6C\n", b""), (b"3 PING*06814F\n", b"")],
        clock, retries=2, reply_timeout_s=0.05)
    with pytest.raises(HardwareError, match=r"after 3 attempts of 0.5 s$"):
        drv.ping()
    assert clock() == pytest.approx(1.5, abs=0.03)
    port.assert_done()


def test_a_reply_that_came_while_the_host_was_not_looking_is_taken(hw, clock):
    """The host is not scheduled from just after its command until past the attempt's
    deadline (a loaded machine), while the reply arrives in time: it looks once more at what
    the port holds before it calls the attempt lost, so one attempt, no retry."""

    class Descheduled(hw.ScriptedPort):
        held = b""

        def write(self, data):
            n = super().write(data)
            self.held, self._rx = bytes(self._rx), bytearray()  # on its way
            return n

        def read(self, size=1):
            if self.held:  # the host's wait ends empty; it runs again 1 s later, the reply
                clock.advance(1.0)  # in the port since
                self._rx += self.held
                self.held = b""
                return b""
            return super().read(size)

    port = Descheduled([(b"1 PING*064728\n", encode_line("1 OK"))], clock)
    drv = RigDriver(port, clock=clock, reply_timeout_s=0.05)
    drv.enabled_once = True
    drv.ping()
    assert drv.sent[-1] == "1 PING*064728" and len(drv.sent) == 1
    port.assert_done()


def test_the_safe_stop_zero_tries_harder_than_other_commands(make, clock):
    """ZERO (and DISABLE) get SAFE_ATTEMPTS (8) attempts where other commands get 1 + retries
    (3): on a noisy link the safe stop was left unconfirmed in about 1 of 8 emulator runs
    (tests/hardware/test_hw_e2e.py, 1 % corrupted bytes). The exact bytes of all 8 tries."""
    from hardware.driver import SAFE_ATTEMPTS

    lines = [b"1 ZERO*06B537\n", b"2 ZERO*069873\n", b"3 ZERO*067350\n", b"4 ZERO*06C2FB\n",
             b"5 ZERO*0629D8\n", b"6 ZERO*06049C\n", b"7 ZERO*06EFBF\n", b"8 ZERO*0677EB\n"]
    assert SAFE_ATTEMPTS == len(lines)
    port, drv = make([(line, b"") for line in lines], clock, retries=2)
    drv.enabled_once = True  # the run's safe stop
    with pytest.raises(HardwareError, match=r"^no reply to ZERO from scripted:// after 8 "):
        drv.zero()
    assert clock() == pytest.approx(8 * 0.2, abs=0.05)
    port.assert_done()


def test_refusal_is_a_one_line_rig_error(make, clock):
    port, drv = make([(b"1 SETI 1.000*0C20C6\n", encode_line("1 ERR 5 NOT_ENABLED"))], clock)
    with pytest.raises(RigError) as info:
        drv.set_current(1.0)
    assert info.value.code == 5 and info.value.verb == "SETI"
    assert str(info.value).startswith("rig refused 'SETI 1.000': ERR 5 NOT_ENABLED")
    assert "\n" not in str(info.value)
    port.assert_done()


def test_protocol_mismatch_and_missing_banner(make, clock):
    port, drv = make([(None, b"READY fmrig 1.0.0 proto=1 reset=power*76\n")], clock)
    with pytest.raises(HardwareError, match=r"^firmware protocol 1, host needs 3 "):
        drv.wait_banner()
    port, drv = make([(None, b"noise\n")], clock, banner_timeout_s=0.5)
    t0 = clock()
    with pytest.raises(HardwareError, match="no READY banner from scripted:// within 0.5 s"):
        drv.wait_banner()
    assert clock() - t0 == pytest.approx(0.5, abs=0.02)


def test_reboot_during_session_is_reported(make, clock):
    port, drv = make([(b"1 PING*064728\n", BANNER)], clock)
    with pytest.raises(HardwareError, match=r"restarted during the session \(reset=power\)"):
        drv.ping()


def test_context_manager_zeroes_then_disables_on_error(make, clock):
    port, drv = make(
        [
            (b"1 SETI 1.000*0C20C6\n", encode_line("1 ERR 5 NOT_ENABLED")),
            (b"2 ZERO*069873\n", encode_line("2 OK 0.000 0.000 90.0 90.0")),
            (b"3 DISABLE*091C78\n", encode_line("3 OK")),
        ],
        clock,
    )
    with pytest.raises(RigError), drv:
        drv.set_current(1.0)
    assert list(drv.sent)[-2:] == ["2 ZERO*069873", "3 DISABLE*091C78"]
    assert drv.zero_sent
    port.assert_done()


@pytest.mark.parametrize("mode", ["read", "write", "empty"])
def test_lost_port_raises_and_zero_is_still_attempted(hw, clock, mode):
    port = hw.BrokenPort([(b"1 ENABLE*08B556\n", encode_line("1 OK"))], clock, mode)
    drv = RigDriver(port, clock=clock)
    with pytest.raises(HardwareError, match=r"^lost port scripted://: "), drv:
        drv.enable()
        drv.set_current(0.5)
    assert drv.zero_sent
    assert [w.split(b" ")[1].split(b"*")[0] for w in port.writes] == [
        b"ENABLE",
        b"SETI",
        b"ZERO",
        b"DISABLE",
    ]
    assert "ZERO" in list(drv.sent)[-2]


def test_context_exit_without_error_raises_if_rig_cannot_be_made_safe(hw, clock):
    port = hw.BrokenPort([], clock, "read")
    with pytest.raises(HardwareError, match="could not leave the rig safe: lost port"):
        with RigDriver(port, clock=clock):
            pass


def test_trace_records_every_line_with_time(make, clock):
    lines = []
    port, drv = make(
        [(None, b"garbage\n" + BANNER), (b"1 PING*064728\n", b"1 OK*04137D\n")],
        clock,
        trace=lambda t, d, line: lines.append((t, d, line)),
    )
    drv.wait_banner()
    drv.ping()
    assert [(d, line) for _, d, line in lines] == [
        ("rx", "garbage"),
        ("rx", BANNER.decode().strip()),
        ("tx", "1 PING*064728"),
        ("rx", "1 OK*04137D"),
    ]
    buf = io.StringIO()
    port, drv = make([(b"1 PING*064728\n", b"1 OK*04137D\n")], clock, trace=buf)
    drv.ping()
    assert buf.getvalue().splitlines()[0].endswith(" tx 1 PING*064728")


# ---------------------------------------------------------------- in-process emulator
def test_session_against_emulator_with_injected_clock(hw, clock):
    port = hw.EmulatorPort(FirmwareEmulator(), clock)
    with RigDriver(port, clock=clock) as drv:
        drv.wait_banner()
        drv.enable()
        drv.set_all(1.0, (30.0, 150.0))
        clock.advance(0.025)
        s = drv.status()
        assert (s["current_a"], s["target_current_a"]) == (0.5, 1.0)
        assert (s["angle1_deg"], s["angle2_deg"]) == (30.0, 150.0)
    emu = port.device
    assert (emu.current_a, emu.enabled, emu.angles_deg) == (0.0, False, (30.0, 150.0))
    assert drv.zero_sent


def test_watchdog_trips_when_host_goes_silent(hw, clock):
    port = hw.EmulatorPort(FirmwareEmulator(), clock)
    drv = RigDriver(port, clock=clock)
    drv.wait_banner()
    drv.enable()
    drv.set_current(1.5)
    clock.advance(0.2)
    drv.ping()  # still fed
    assert port.device.current_a == 1.5
    clock.advance(0.26)  # silence
    events = drv.read_events(timeout_s=0.05)
    assert [e.name for e in events] == ["WDT"]
    assert port.device.current_a == 0.0
    with pytest.raises(RigError, match="NOT_ENABLED") as info:
        drv.set_current(0.5)
    assert info.value.code == 5
    assert drv.status()["watchdog_tripped"] is True
    drv.enable()
    assert drv.status()["watchdog_tripped"] is False


def test_driver_survives_a_lossy_slow_link(hw, clock):
    link = FaultyLink(
        FirmwareEmulator(), rx_corrupt_prob=0.01, tx_corrupt_prob=0.01, reply_delay_s=0.01, seed=2
    )
    drv = RigDriver(hw.EmulatorPort(link, clock), clock=clock, retries=5, reply_timeout_s=0.05)
    drv.wait_banner()
    drv.enable()
    for k in range(40):
        ack = drv.set_all(0.5, (float(k), 90.0))
        assert ack.angle1_deg == float(k)
    assert drv._parser.bad_frame + drv.stale_replies > 0  # faults did happen
    assert link.emulator.target_current_a == 0.5


# ---------------------------------------------------------------- real transports
def test_loop_url_round_trip():
    port = open_port("loop://")
    port.write(b"1 OK*04137D\n")  # the "device" answer, queued ahead of our own echo
    drv = RigDriver(port, reply_timeout_s=0.2)
    assert drv.ping() < 0.2
    assert drv.last_sent == "1 PING*064728"
    port.close()


def test_open_port_errors_name_the_port(hw, tmp_path):
    missing = str(tmp_path / "ttyNOPE")
    with pytest.raises(HardwareError, match=f"^cannot open port {missing}: no such device$"):
        open_port(missing)
    emu = hw.PtyEmulator()
    try:
        first = open_port(emu.path)
        with pytest.raises(HardwareError, match="busy"):
            open_port(emu.path)
        first.close()
    finally:
        emu.close()


def test_session_over_a_real_pty(pty_emulator):
    port = open_port(pty_emulator.path)
    pty_emulator.start()  # boots now, like an Arduino reset by the port opening
    drv = RigDriver(port, banner_timeout_s=2.0, reply_timeout_s=0.5)
    with drv:
        assert drv.wait_banner().reset_cause == "power"
        assert drv.hello().fw_name == "fmrig"
        drv.enable()
        drv.set_angle(2, 45.5)
        ack = drv.set_all(0.3, (12.0, 45.5))
        assert (ack.angle1_deg, ack.angle2_deg) == (12.0, 45.5)
        status = drv.status()
        assert status["target_current_a"] == 0.3 and status["enabled"]
        assert 0.0 <= status["current_a"] <= 0.3
    emu = pty_emulator.emulator
    assert (emu.current_a, emu.enabled) == (0.0, False)
    assert drv.zero_sent and [s.split()[1].split("*")[0] for s in list(drv.sent)[-2:]] == [
        "ZERO",
        "DISABLE",
    ]
    assert pty_emulator.received.endswith(drv.last_sent.encode() + b"\n")
    port.close()


def test_watchdog_over_pty_with_offset_clock(hw):
    offset = [0.0]
    emu = hw.PtyEmulator(clock=lambda: time.monotonic() + offset[0])
    try:
        port = open_port(emu.path)
        emu.start()
        drv = RigDriver(port, banner_timeout_s=2.0, reply_timeout_s=0.5)
        drv.wait_banner()
        drv.enable()
        drv.set_current(1.0)
        offset[0] += 0.3  # the host "goes silent" for 300 ms of emulator time
        events = drv.read_events(timeout_s=0.5)
        assert [e.name for e in events] == ["WDT"]
        assert emu.emulator.watchdog_tripped and emu.emulator.current_a == 0.0
        port.close()
    finally:
        emu.close()


def test_unplugged_pty_is_a_lost_port(hw):
    emu = hw.PtyEmulator()
    try:
        port = open_port(emu.path)
        emu.start()
        drv = RigDriver(port, banner_timeout_s=2.0, reply_timeout_s=0.3, retries=0)
        drv.wait_banner()
        emu.unplug()
        os.close(emu.slave)  # the last reference: reads on the port now fail
        emu.slave = -1
        with pytest.raises(HardwareError, match="lost port|no reply"):
            drv.ping()
        port.close()
    finally:
        emu.close()


# ---------------------------------------------------------------- issue 18: acks, banners, busy
def test_ack_that_differs_from_the_command_is_resent(make, clock):
    """A line damaged so that the checksum still holds (protocol 1: ``12.7`` -> ``127.0``)
    is caught by comparing the acknowledgement with the command: sent again, new seq."""
    sent = encode_line("1 SET 0.956 12.7 90.0")
    resent = encode_line("2 SET 0.956 12.7 90.0")
    port, drv = make(
        [
            (sent, encode_line("1 OK 0.100 0.956 127.0 90.0")),  # applied 127.0 deg
            (resent, encode_line("2 OK 0.120 0.956 12.7 90.0")),
        ],
        clock,
    )
    ack = drv.set_all(0.956, (12.7, 90.0))
    assert (ack.angle1_deg, ack.target_current_a, ack.current_a) == (12.7, 0.956, 0.12)
    assert drv.ack_mismatches == 1
    port.assert_done()


def test_acks_that_never_match_are_a_link_error(make, clock):
    from hardware.driver import LinkError

    pairs = []
    for seq in (1, 2, 3):
        body = b"%d SETI 0.560" % seq
        reply = encode_line(f"{seq} OK 0.000 0.056 90.0 90.0")  # 0.56 read as 0.056
        pairs.append((encode_line(body.decode()), reply))
    port, drv = make(pairs, clock)
    with pytest.raises(LinkError, match="did not match the command in 3 of 3 attempts"):
        drv.set_current(0.56)
    assert drv.ack_mismatches == 3
    port.assert_done()


def test_zero_ack_must_show_zero(make, clock):
    port, drv = make(
        [
            (encode_line("1 ZERO"), encode_line("1 OK 0.500 0.000 90.0 90.0")),
            (encode_line("2 ZERO"), encode_line("2 OK 0.000 0.000 90.0 90.0")),
        ],
        clock,
    )
    assert drv.zero().current_a == 0.0 and drv.ack_mismatches == 1
    port.assert_done()


def test_banner_with_an_unreadable_protocol_is_named(make, clock):
    port, drv = make([(None, encode_line("READY fmrig 2.0.0 proto=x reset=power"))], clock)
    with pytest.raises(HardwareError, match=r"^firmware protocol 'x', host needs 3$"):
        drv.wait_banner()
    assert clock() < 0.1  # at once, not after the banner timeout


def test_port_open_in_a_program_that_does_not_lock_it_is_busy(clock, tmp_path):
    """The exclusive open succeeds (the other program took no lock), the banner never comes:
    the host names the other program instead of blaming the firmware."""
    import subprocess
    import sys
    import tty

    from hardware.driver import port_users

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    holder = subprocess.Popen([sys.executable, "-c", f"f = open({path!r}, 'rb'); input()"],
                              stdin=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 10
        while not port_users(path) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert port_users(path), "the holder never opened the port"
        with pytest.raises(HardwareError, match=rf"^cannot open port {path}: busy \(also open "
                                                r"in pid \d+ \(python"):
            open_port(path)  # at once, not after the banner timeout
        # opened before the other program came: the banner timeout names it
        port = serial.serial_for_url(path, timeout=0.01)
        drv = RigDriver(port, banner_timeout_s=0.2)
        with pytest.raises(HardwareError, match=rf"port {path} is busy: also open in pid "):
            drv.wait_banner()
        port.close()
    finally:
        holder.kill()
        holder.wait()
        holder.stdin.close()
        os.close(master)
        os.close(slave)
    assert port_users(path) == []


def test_port_locked_by_another_hw_run_names_the_holders_pid(tmp_path):
    """A second `hw run` on a port the first holds (pyserial's exclusive flock): the one
    line names the holder's pid (from /proc/locks), not only "busy"."""
    import subprocess
    import sys
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    code = (f"import serial; p = serial.serial_for_url({path!r}, exclusive=True); "
            "print('locked', flush=True); input()")
    holder = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        from hardware.driver import lock_holders

        held = lock_holders(path)
        assert len(held) == 1 and held[0].startswith(f"pid {holder.pid} (python"), held
        with pytest.raises(HardwareError, match=rf"^cannot open port {path}: busy \(locked by "
                                                rf"pid {holder.pid} \(python"):
            open_port(path)
    finally:
        holder.kill()
        holder.wait()
        holder.stdin.close()
        holder.stdout.close()
        os.close(master)
        os.close(slave)


def test_tcdrain_error_of_an_unplugged_pty_is_a_lost_port(make, clock):
    """pyserial's flush() raises termios.error (not an OSError) once the device side is gone:
    it must end as the one-line "lost port", not a traceback."""
    termios = pytest.importorskip("termios")
    port, drv = make([], clock)

    def flush():
        raise termios.error(5, "Input/output error")

    port.write = lambda data: len(data)
    port.flush = flush
    with pytest.raises(HardwareError, match=r"^lost port scripted://: \[Errno 5\] Input/output"):
        drv.ping()


def test_damaged_reply_is_resent_at_once_not_after_the_timeout(make, clock):
    """A reply that arrives damaged (bad checksum) would otherwise cost the whole reply
    timeout; the driver resends as soon as it sees it."""
    bad = bytearray(encode_line("1 OK"))
    bad[0] ^= 0x04
    port, drv = make([(b"1 PING*064728\n", bytes(bad)), (b"2 PING*066A6C\n", b"2 OK*04CBFF\n")],
                     clock)
    drv.ping()
    assert clock() < 0.05  # well under the 0.2 s reply timeout
    assert drv.damaged_replies == 1
    port.assert_done()
