// rig_firmware.ino: thin Arduino (AVR, e.g. Uno/Nano) shell around rig_core.
//
// Everything that decides anything (protocol, watchdog, clamps, slew, I^2 t) is in
// rig_core.cpp, which is unit-tested on the host; this file only moves bytes and drives pins.
// The Arduino tools want a sketch folder named like the sketch and compile every .cpp in it
// (test_core.cpp has its own main()), so build from a copy of just these four files
// (rig_commands.h is generated from hardware/commands.py, the command table):
//   mkdir -p /tmp/rig_firmware
//   cp rig_firmware.ino rig_core.h rig_core.cpp rig_commands.h /tmp/rig_firmware
//   arduino-cli compile --fqbn arduino:avr:uno /tmp/rig_firmware
//
// Channels (issue 29): RIG_N_SERVOS servos and RIG_N_COILS coil channels, default the
// paper's layout (2 and 1); build with e.g. -DRIG_N_SERVOS=5 for the three-marbles layout.
// rig_core.h refuses at compile time a count beyond the board's pins (BOARD_MAX_*, from
// hardware/commands.py's BOARDS).
//
// Wiring of the Uno (edit the pin tables to match the rig):
//   COIL_PWM 3 -> coil 1's H-bridge / current driver PWM input (Timer2, ~490 Hz; pins 9/10
//                 lose PWM because the Servo library takes Timer1); coils 2-4: 5, 6, 11
//   COIL_DIR 4 -> coil 1's H-bridge direction (HIGH = positive current = B along +z); 2, 8, 12
//   EN_PIN  7  -> the H-bridges' enable (LOW = outputs off; also the state during reset, with
//                 a pull-down resistor on the board, so a resetting MCU never drives the coils)
//   SERVO 9, 10 -> magnet servos 1 and 2; servos 3-8 on A0-A5
// The Mega 2560: coil PWM 3, 5, 6, 2, 8, 9, 10, 11, DIR 4, 22-28, EN 7, servos 30-37.
#include <Servo.h>
#include <avr/wdt.h>

#include "rig_core.h"

namespace {

#if defined(__AVR_ATmega2560__)
const uint8_t COIL_PWM[8] = {3, 5, 6, 2, 8, 9, 10, 11};
const uint8_t COIL_DIR[8] = {4, 22, 23, 24, 25, 26, 27, 28};
const uint8_t SERVO_PIN[8] = {30, 31, 32, 33, 34, 35, 36, 37};
#else  // Uno / Nano (ATmega328P)
const uint8_t COIL_PWM[4] = {3, 5, 6, 11};
const uint8_t COIL_DIR[4] = {4, 2, 8, 12};
const uint8_t SERVO_PIN[8] = {9, 10, A0, A1, A2, A3, A4, A5};
#endif
const uint8_t EN_PIN = 7;
// Current at 100 % duty with this driver and coil, mA. Open loop: duty = |I| / FULL_SCALE.
// A driver with its own current loop takes the same PWM as a set-point.
const int32_t FULL_SCALE_MA = 2500;
const uint16_t SERVO_MIN_US = 544;   // Servo library defaults for 0 deg ...
const uint16_t SERVO_MAX_US = 2400;  // ... and 180 deg

rig::Config config() {
  rig::Config cfg;
  cfg.n_servos = RIG_N_SERVOS;
  cfg.n_coils = RIG_N_COILS;
  return cfg;
}

rig::Core core(config());
Servo servo[RIG_N_SERVOS > 0 ? RIG_N_SERVOS : 1];

}  // namespace

// The I^2 t state across resets: .noinit is not cleared by the C runtime, so an external
// (DTR auto-reset when the host opens the port), watchdog or software reset finds the last
// copy; after power-on it is garbage, its checksum fails and the core assumes a hot coil.
rig::Retained retained __attribute__((section(".noinit")));

// MCUSR survives the reset only until someone clears it; read it before main() (.init3) and
// disable the hardware watchdog, or a watchdog reset would repeat forever (the timer stays
// armed at its shortest period after a watchdog reset). Optiboot clears MCUSR itself and
// hands the old value over in r2; the value read here is then 0 and reported as "software".
uint8_t mcusr_mirror __attribute__((section(".noinit")));
void read_mcusr() __attribute__((naked, used, section(".init3")));
void read_mcusr() {
  mcusr_mirror = MCUSR;
  MCUSR = 0;
  wdt_disable();
}

static rig::ResetCause reset_cause() {
  if (mcusr_mirror & _BV(WDRF)) return rig::ResetCause::Watchdog;
  if (mcusr_mirror & _BV(BORF)) return rig::ResetCause::Brownout;
  if (mcusr_mirror & _BV(PORF)) return rig::ResetCause::Power;
  if (mcusr_mirror & _BV(EXTRF)) return rig::ResetCause::External;  // reset pin / DTR
  return rig::ResetCause::Software;
}

// Every coil channel's PWM and direction; the shared enable is on while enabled and any
// channel drives a current.
static void apply_currents() {
  bool any = false;
  for (int ch = 1; ch <= RIG_N_COILS; ++ch) {
    int32_t ma = core.current_ma(ch);
    int32_t mag = ma < 0 ? -ma : ma;
    if (mag > FULL_SCALE_MA) mag = FULL_SCALE_MA;
    uint8_t duty = (uint8_t)((mag * 255 + FULL_SCALE_MA / 2) / FULL_SCALE_MA);
    digitalWrite(COIL_DIR[ch - 1], ma >= 0 ? HIGH : LOW);
    analogWrite(COIL_PWM[ch - 1], duty);
    any = any || duty > 0;
  }
  digitalWrite(EN_PIN, (core.enabled() && any) ? HIGH : LOW);
}

static void apply_servo(Servo& s, int32_t ddeg) {
  // 0.1 deg resolution: writeMicroseconds instead of write(int deg).
  int32_t us = SERVO_MIN_US + (int32_t)(SERVO_MAX_US - SERVO_MIN_US) * ddeg / 1800;
  s.writeMicroseconds((int)us);
}

static void flush_output() {
  if (core.output_len()) {
    Serial.write((const uint8_t*)core.output(), core.output_len());
    core.clear_output();
  }
}

void setup() {
  pinMode(EN_PIN, OUTPUT);
  digitalWrite(EN_PIN, LOW);
  for (int k = 0; k < RIG_N_COILS; ++k) {
    pinMode(COIL_DIR[k], OUTPUT);
    pinMode(COIL_PWM[k], OUTPUT);
    analogWrite(COIL_PWM[k], 0);
  }
  Serial.begin(115200);
  core.begin(millis(), reset_cause(), &retained);
  core.retain(&retained);
  for (int k = 0; k < RIG_N_SERVOS; ++k) {
    apply_servo(servo[k], core.angle_ddeg(k + 1));  // set the pulse before attach: no jump
    servo[k].attach(SERVO_PIN[k], SERVO_MIN_US, SERVO_MAX_US);
  }
  flush_output();  // READY banner
  // Hardware watchdog: if loop() ever hangs, the MCU resets (coil off via EN pull-down) and
  // the next banner says reset=watchdog.
  wdt_enable(WDTO_250MS);
}

void loop() {
  wdt_reset();
  core.tick(millis());
  core.retain(&retained);
  flush_output();  // "! WDT" / "! THERMAL"
  // Bounded: a flood of input must not starve tick() and wdt_reset(); the rest waits in the
  // UART buffer for the next iteration (or is lost there, which the protocol detects).
  for (size_t n = 0; n < rig::RX_PER_LOOP && Serial.available() > 0; ++n) {
    core.feed_byte((uint8_t)Serial.read());
    flush_output();  // one line at a time keeps the output buffer small
  }
  core.retain(&retained);
  apply_currents();
  for (int k = 0; k < RIG_N_SERVOS; ++k) apply_servo(servo[k], core.angle_ddeg(k + 1));
}
