// test_core.cpp: host unit test of rig_core on the shared vectors (build/vectors.inc is
// generated from ../testvectors/protocol_vectors.json by gen_vectors.py; see Makefile).
// Exits 0 when every step matches, 1 otherwise, printing each mismatch.
//
// `test_core --replay [N_SERVOS N_COILS]` instead reads steps from stdin, one per line:
// "<t_ms> <hex bytes>" ("-" for none), and prints per step "<output hex or -> <state>", so a
// test can compare this core with hardware/emulator_core.py on long random scripts; with
// channel counts (issue 29) the state also lists every coil channel and servo.
//
// After the vectors, main() runs the per-channel unit tests (channel_tests): each coil
// channel's own I^2 t budget and trip, the watchdog, ZERO and DISABLE zeroing every channel,
// the retained per-channel thermal state across resets.
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rig_core.h"

namespace {

constexpr int32_t UNCHECKED = INT32_MIN;

struct Step {
  uint32_t t_ms;
  const char* rx;  // nullptr: nothing sent
  size_t rx_len;
  const char* expect;  // every expected line, each '\n' terminated
  int32_t current_ma, target_ma, angle1_ddeg, angle2_ddeg, enabled, wdt, thermal;
  int reboot_cause;     // -1: none; else reboot (a rig::ResetCause) before this step's tick
  bool retained_lost;  // the reboot finds the retained thermal copy corrupted
};

struct Case {
  const char* name;
  uint32_t boot_ms;
  rig::ResetCause cause;
  const Step* steps;
  size_t n_steps;
  int n_servos, n_coils;  // the channels the core drives (protocol 3's 2 and 1 by default)
};

#include "vectors.inc"

int failures = 0;

void check(const Case& c, size_t i, const char* what, int32_t want, int32_t got) {
  if (want == UNCHECKED || want == got) return;
  printf("FAIL %s step %zu: %s = %ld, expected %ld\n", c.name, i, what, (long)got, (long)want);
  ++failures;
}

int hex_nibble(int c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// The firmware flushes its output after every received byte (rig_firmware.ino), so the
// runners collect it byte by byte too: the output limit applies to what one byte produces.
struct Collected {
  char buf[8192];
  size_t len = 0;
  void take(rig::Core& core) {
    for (size_t i = 0; i < core.output_len() && len + 1 < sizeof buf; ++i) buf[len++] = core.output()[i];
    buf[len] = '\0';
    core.clear_output();
  }
};

// The vectors and replays were written for a 1.2 A continuous rating, which trips sooner than
// the 1.6 A default (the Python runner pins the same value).
rig::Config vector_config() {
  rig::Config cfg;
  cfg.current_cont_ma = 1200;
  return cfg;
}

void reboot(rig::Core& core, uint32_t t, rig::ResetCause cause, bool lost) {
  rig::Retained r;
  core.retain(&r);
  if (lost) r.check ^= 0x5A5A;
  core.begin(t, cause, &r);
}

int replay(int n_servos, int n_coils) {
  rig::Config cfg = vector_config();
  bool channels = n_servos >= 0;
  if (channels) {
    cfg.n_servos = n_servos;
    cfg.n_coils = n_coils;
  }
  rig::Core core(cfg);
  core.begin(0, rig::ResetCause::Power);
  static char buf[4096];
  static Collected out;
  while (fgets(buf, sizeof buf, stdin)) {
    char* p = buf;
    out.len = 0;
    if (*p == 'R') {  // "R <t_ms> <cause 0..4> <lost 0/1>": reboot with the retained copy
      ++p;
      uint32_t t = (uint32_t)strtoul(p, &p, 10);
      int cause = (int)strtol(p, &p, 10);
      int lost = (int)strtol(p, &p, 10);
      reboot(core, t, (rig::ResetCause)cause, lost != 0);
      out.take(core);
    } else {
      uint32_t t = (uint32_t)strtoul(p, &p, 10);
      core.tick(t);
      out.take(core);
      while (*p == ' ') ++p;
      while (hex_nibble(p[0]) >= 0 && hex_nibble(p[1]) >= 0) {
        core.feed_byte((uint8_t)(hex_nibble(p[0]) * 16 + hex_nibble(p[1])));
        out.take(core);
        p += 2;
      }
    }
    if (out.len == 0) printf("-");
    for (size_t i = 0; i < out.len; ++i) printf("%02x", (uint8_t)out.buf[i]);
    printf(" %ld %ld %ld %ld %d %d %d %" PRId64, (long)core.current_ma(),
           (long)core.target_ma(), (long)core.angle_ddeg(1), (long)core.angle_ddeg(2),
           core.enabled() ? 1 : 0, core.watchdog_tripped() ? 1 : 0,
           core.thermal_tripped() ? 1 : 0, core.thermal_used());
    for (int ch = 1; channels && ch <= core.n_coils(); ++ch) {
      printf(" c%d:%ld/%ld/%d/%" PRId64, ch, (long)core.current_ma(ch), (long)core.target_ma(ch),
             core.thermal_tripped(ch) ? 1 : 0, core.thermal_used(ch));
    }
    for (int k = 1; channels && k <= core.n_servos(); ++k) printf(" s%d:%ld", k, (long)core.angle_ddeg(k));
    printf("\n");
  }
  return 0;
}

// ---------------------------------------------------------------- per-channel unit tests
int channel_failures = 0;

void expect(bool ok, const char* what) {
  if (!ok) {
    printf("FAIL channels: %s\n", what);
    ++channel_failures;
  }
}

// Feed one framed command line "<body>" (the trailer is computed here).
void send(rig::Core& core, const char* body) {
  static const char hex[] = "0123456789ABCDEF";
  char line[96];
  size_t n = strlen(body);
  memcpy(line, body, n);
  line[n] = '*';
  line[n + 1] = hex[(n >> 4) & 0x0F];
  line[n + 2] = hex[n & 0x0F];
  uint16_t crc = rig::crc16((const uint8_t*)line, n + 3);
  for (int k = 0; k < 4; ++k) line[n + 3 + k] = hex[(crc >> (12 - 4 * k)) & 0x0F];
  line[n + 7] = '\n';
  for (size_t i = 0; i < n + 8; ++i) core.feed_byte((uint8_t)line[i]);
}

bool output_has(rig::Core& core, const char* text) {
  bool found = strstr(core.output(), text) != nullptr;
  core.clear_output();
  return found;
}

void channel_tests() {
  rig::Config cfg;  // the firmware's defaults: I_cont 1.6 A, budget 4 A^2 s, 20 A/s
  cfg.n_servos = 5;
  cfg.n_coils = 3;
  rig::Core core(cfg);
  core.begin(0, rig::ResetCause::Power);
  core.clear_output();
  uint32_t t = 0;
  core.tick(t);
  send(core, "1 ENABLE");
  send(core, "2 SETC 2 2.000");
  send(core, "3 SET 1.000 10.0 20.0");
  send(core, "4 SETV 3 30.0 40.0 50.0");
  expect(output_has(core, "4 OK 3 30.0 40.0 50.0"), "SETV acknowledges servos 3..5");
  expect(core.angle_ddeg(5) == 500 && core.angle_ddeg(1) == 100, "SET/SETV set the servos");
  // 2 A on coil 2: its budget lasts 4 / (4 - 2.56) = 2.78 s; coil 1 at 1 A never trips
  char body[32];
  int seq = 5;
  bool tripped_at_right_time = false;
  while (t < 3500) {
    t += 10;
    core.tick(t);
    if (core.thermal_tripped(2) && !tripped_at_right_time) {
      tripped_at_right_time = t >= 2780 && t <= 2900;
      expect(strstr(core.output(), "! THERMAL 2") != nullptr, "coil 2's trip says its channel");
    }
    snprintf(body, sizeof body, "%d PING", seq++ % 60000);
    send(core, body);
    core.clear_output();
  }
  expect(tripped_at_right_time, "coil 2 trips after 2.78 s at 2 A");
  expect(core.current_ma(2) == 0 && core.target_ma(2) == 0, "the trip zeroes coil 2");
  expect(core.current_ma(1) == 1000 && !core.thermal_tripped(1), "coil 1 goes on at 1 A");
  expect((core.flags() & rig::FLAG_THERMAL) != 0, "flag 2 while any coil is tripped");
  send(core, "9001 SETC 2 0.500");
  expect(output_has(core, "9001 ERR 6 THERMAL_LIMIT"), "coil 2 refused while tripped");
  send(core, "9002 SETC 3 0.500");
  expect(output_has(core, "9002 OK 3"), "coil 3 still accepted");
  send(core, "9003 STATC 2");
  // cooling at 0 A since the trip (2.56 A^2 s per s): 0.596 of the budget still in use
  expect(output_has(core, "c=2 i=0.000 it=0.000 therm=0.596 trip=1"), "STATC reports coil 2");
  send(core, "9004 SETC 4 0.100");
  expect(output_has(core, "9004 ERR 4 OUT_OF_RANGE"), "channel 4 of 3 is out of range");
  send(core, "9005 SETV 4 1.0 1.0 1.0");
  expect(output_has(core, "9005 ERR 4 OUT_OF_RANGE"), "SETV 4 reaches servo 6 of 5");
  // the retained copy keeps each channel's sum across a reset
  rig::Retained r;
  core.retain(&r);
  rig::Core again(cfg);
  again.begin(t, rig::ResetCause::External, &r);
  expect(again.thermal_tripped(2) && !again.thermal_tripped(1) &&
             again.thermal_used(2) == core.thermal_used(2),
         "a reset keeps coil 2's trip and sum, coil 1's too");
  expect(strstr(again.output(), "therm=0.596") != nullptr, "the banner reports the hottest coil");
  r.check ^= 0x5A5A;
  rig::Core lost(cfg);
  lost.begin(t, rig::ResetCause::External, &r);
  expect(lost.thermal_tripped(1) && lost.thermal_tripped(3), "a lost copy: every coil cools first");
  // the command watchdog zeroes every channel: nothing answered OK for 250 ms
  core.tick(t += 1000);  // coil 2 cools below the release level (and the watchdog trips)
  expect(!core.thermal_tripped(2), "coil 2's trip released once it cooled");
  send(core, "9005 ENABLE");
  send(core, "9006 SETC 3 1.200");
  send(core, "9007 SETC 2 0.800");
  send(core, "9008 SETI 0.600");
  core.tick(t += 100);
  expect(core.current_ma(3) == 1200 && core.current_ma(2) == 800 && core.current_ma(1) == 600,
         "three channels drive their own currents");
  core.clear_output();
  core.tick(t += 250);
  expect(output_has(core, "! WDT"), "the watchdog trips");
  expect(core.current_ma(1) == 0 && core.current_ma(2) == 0 && core.current_ma(3) == 0 &&
             core.target_ma(3) == 0 && !core.enabled(),
         "the watchdog zeroes every coil channel");
  expect(core.angle_ddeg(5) == 500, "servos hold");
  // ZERO and DISABLE zero every channel too
  send(core, "9009 ENABLE");
  send(core, "9010 SETC 3 1.000");
  core.tick(t += 100);
  send(core, "9011 ZERO");
  expect(core.current_ma(3) == 0 && core.target_ma(3) == 0, "ZERO zeroes coil 3 at once");
  send(core, "9012 SETC 2 1.000");
  core.tick(t += 100);
  send(core, "9013 DISABLE");
  expect(core.current_ma(2) == 0 && !core.enabled(), "DISABLE zeroes coil 2 at once");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc > 1 && strcmp(argv[1], "--replay") == 0) {
    return argc > 3 ? replay(atoi(argv[2]), atoi(argv[3])) : replay(-1, 0);
  }
  size_t n_cases = sizeof(cases) / sizeof(cases[0]), n_steps = 0;
  for (size_t ci = 0; ci < n_cases; ++ci) {
    const Case& c = cases[ci];
    rig::Config cfg = vector_config();
    cfg.n_servos = c.n_servos;
    cfg.n_coils = c.n_coils;
    rig::Core core(cfg);
    core.begin(c.boot_ms, c.cause);
    for (size_t i = 0; i < c.n_steps; ++i, ++n_steps) {
      const Step& s = c.steps[i];
      static Collected out;
      out.len = 0;
      out.buf[0] = '\0';
      if (s.reboot_cause >= 0) {
        reboot(core, s.t_ms, (rig::ResetCause)s.reboot_cause, s.retained_lost);
        out.take(core);
      }
      core.tick(s.t_ms);
      out.take(core);
      for (size_t k = 0; s.rx && k < s.rx_len; ++k) {
        core.feed_byte((uint8_t)s.rx[k]);
        out.take(core);
      }
      size_t want_len = strlen(s.expect);
      if (out.len != want_len || memcmp(out.buf, s.expect, want_len) != 0) {
        printf("FAIL %s step %zu (t=%lu ms):\n  got:      [%s]\n  expected: [%s]\n", c.name, i,
               (unsigned long)s.t_ms, out.buf, s.expect);
        ++failures;
      }
      check(c, i, "current_ma", s.current_ma, core.current_ma());
      check(c, i, "target_ma", s.target_ma, core.target_ma());
      check(c, i, "angle1_ddeg", s.angle1_ddeg, core.angle_ddeg(1));
      check(c, i, "angle2_ddeg", s.angle2_ddeg, core.angle_ddeg(2));
      check(c, i, "enabled", s.enabled, core.enabled() ? 1 : 0);
      check(c, i, "wdt", s.wdt, core.watchdog_tripped() ? 1 : 0);
      check(c, i, "thermal", s.thermal, core.thermal_tripped() ? 1 : 0);
    }
  }
  printf("%s: %zu cases, %zu steps, %d failures\n", failures ? "FAILED" : "OK", n_cases, n_steps,
         failures);
  channel_tests();
  printf("%s: per-channel tests, %d failures\n", channel_failures ? "FAILED" : "OK",
         channel_failures);
  return failures || channel_failures ? 1 : 0;
}
