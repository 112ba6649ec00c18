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
// Wiring (edit the pin constants to match the rig):
//   PWM_PIN 3  -> H-bridge / current driver PWM input (Timer2, ~490 Hz; pins 9/10 lose PWM
//                 because the Servo library takes Timer1)
//   DIR_PIN 4  -> H-bridge direction (HIGH = positive current = B along +z)
//   EN_PIN  7  -> H-bridge enable (LOW = outputs off; also the state during reset, with a
//                 pull-down resistor on the board, so a resetting MCU never drives the coils)
//   SERVO1_PIN 9, SERVO2_PIN 10 -> magnet servos
#include <Servo.h>
#include <avr/wdt.h>

#include "rig_core.h"

namespace {

const uint8_t PWM_PIN = 3;
const uint8_t DIR_PIN = 4;
const uint8_t EN_PIN = 7;
const uint8_t SERVO1_PIN = 9;
const uint8_t SERVO2_PIN = 10;
// Current at 100 % duty with this driver and coil, mA. Open loop: duty = |I| / FULL_SCALE.
// A driver with its own current loop takes the same PWM as a set-point.
const int32_t FULL_SCALE_MA = 2500;
const uint16_t SERVO_MIN_US = 544;   // Servo library defaults for 0 deg ...
const uint16_t SERVO_MAX_US = 2400;  // ... and 180 deg

rig::Core core;
Servo servo1, servo2;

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

static void apply_current(int32_t ma) {
  int32_t mag = ma < 0 ? -ma : ma;
  if (mag > FULL_SCALE_MA) mag = FULL_SCALE_MA;
  uint8_t duty = (uint8_t)((mag * 255 + FULL_SCALE_MA / 2) / FULL_SCALE_MA);
  digitalWrite(DIR_PIN, ma >= 0 ? HIGH : LOW);
  analogWrite(PWM_PIN, duty);
  digitalWrite(EN_PIN, (core.enabled() && duty > 0) ? HIGH : LOW);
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
  pinMode(DIR_PIN, OUTPUT);
  pinMode(PWM_PIN, OUTPUT);
  analogWrite(PWM_PIN, 0);
  Serial.begin(115200);
  core.begin(millis(), reset_cause(), &retained);
  core.retain(&retained);
  apply_servo(servo1, core.angle_ddeg(1));  // set the pulse before attach: no jump
  apply_servo(servo2, core.angle_ddeg(2));
  servo1.attach(SERVO1_PIN, SERVO_MIN_US, SERVO_MAX_US);
  servo2.attach(SERVO2_PIN, SERVO_MIN_US, SERVO_MAX_US);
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
  apply_current(core.current_ma());
  apply_servo(servo1, core.angle_ddeg(1));
  apply_servo(servo2, core.angle_ddeg(2));
}
