// test_core.cpp: host unit test of rig_core on the shared vectors (build/vectors.inc is
// generated from ../testvectors/protocol_vectors.json by gen_vectors.py; see Makefile).
// Exits 0 when every step matches, 1 otherwise, printing each mismatch.
#include <stdint.h>
#include <stdio.h>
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
};

struct Case {
  const char* name;
  uint32_t boot_ms;
  rig::ResetCause cause;
  const Step* steps;
  size_t n_steps;
};

#include "vectors.inc"

int failures = 0;

void check(const Case& c, size_t i, const char* what, int32_t want, int32_t got) {
  if (want == UNCHECKED || want == got) return;
  printf("FAIL %s step %zu: %s = %ld, expected %ld\n", c.name, i, what, (long)got, (long)want);
  ++failures;
}

}  // namespace

int main() {
  size_t n_cases = sizeof(cases) / sizeof(cases[0]), n_steps = 0;
  for (size_t ci = 0; ci < n_cases; ++ci) {
    const Case& c = cases[ci];
    rig::Core core;
    core.begin(c.boot_ms, c.cause);
    for (size_t i = 0; i < c.n_steps; ++i, ++n_steps) {
      const Step& s = c.steps[i];
      core.tick(s.t_ms);
      for (size_t k = 0; s.rx && k < s.rx_len; ++k) core.feed_byte((uint8_t)s.rx[k]);
      if (core.output_len() != strlen(s.expect) || memcmp(core.output(), s.expect, strlen(s.expect)) != 0) {
        printf("FAIL %s step %zu (t=%lu ms):\n  got:      [%s]\n  expected: [%s]\n", c.name, i,
               (unsigned long)s.t_ms, core.output(), s.expect);
        ++failures;
      }
      core.clear_output();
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
  return failures ? 1 : 0;
}
