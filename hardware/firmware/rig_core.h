// rig_core.h: protocol, command handling and every safety rule of the rig firmware.
//
// Portable C++17: no Arduino headers, no heap, no floating point (AVR doubles are 32-bit,
// and integer units make this core and hardware/emulator_core.py round identically).
// Units inside: current in mA, angles in 0.1 deg, time in ms (32-bit millis(), wraps),
// thermal budget in mA^2 ms (1e-9 A^2 s). The protocol is in hardware/PROTOCOL.md.
//
// Use: Core core; core.begin(millis(), cause); then every loop: core.tick(millis()),
// core.feed_byte(b) for each received byte, write core.output() and core.clear_output(),
// and apply core.current_ma(ch) / core.angle_ddeg(i) to the hardware.
//
// Channels (issue 29): cfg.n_servos servos and cfg.n_coils coil channels, up to the
// protocol's 8 each and the board's pins (BOARD_MAX_*, rig_commands.h). Each coil channel has
// its own set-point, slew limiter and I^2 t budget; the command watchdog, ZERO and DISABLE
// zero every channel. The build's counts are RIG_N_SERVOS / RIG_N_COILS (default: the
// paper's layout, 2 servos and 1 coil); the AVR build sizes its arrays to them, the host
// build to the protocol's maxima so the unit tests can run any count.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "rig_commands.h"  // the command table, generated from hardware/commands.py

namespace rig {

constexpr int PROTOCOL_VERSION = 3;
constexpr const char* FW_NAME = "fmrig";
constexpr const char* FW_VERSION = "3.0.0";
constexpr size_t RX_MAX = 64;     // longest accepted line, bytes, without '\n'
constexpr size_t TX_CAP = 256;    // queued output bytes; a line that does not fit is dropped
constexpr size_t LINE_MAX = 120;  // longest line the core emits (STATUS is about 90)
constexpr int MAX_TOKENS = MAX_ARGS + 3;  // "<seq> SET i a1 a2" is 5 tokens; one more tells
                                          // a line with too many
constexpr size_t LEN_DIGITS = 2;  // "*LL": the body's length in uppercase hex
constexpr size_t CRC_DIGITS = 4;  // "XXXX": CRC-16/CCITT-FALSE of "<body>*LL", uppercase hex
constexpr size_t TRAILER = 1 + LEN_DIGITS + CRC_DIGITS;  // "*LLXXXX"
// Received bytes handled per loop() iteration at most, so a flood of input can never starve
// tick() (watchdog, slew, I^2 t) or the hardware watchdog reset: 64 bytes take 5.6 ms at
// 115200 baud, and the UART buffer holds 64 more.
constexpr size_t RX_PER_LOOP = 64;
// Replies about damaged lines (ERR 1, 7, 8) between two ticks at most; more are dropped
// (flag 4 is still set). Garbage then cannot make the firmware write many times the bytes
// it receives ("x\n" -> a 25-byte "! ERR 8 BAD_FRAME"), so Serial.write never blocks the
// loop; the host sends one line at a time and never needs more.
constexpr int FRAME_ERRORS_PER_TICK = 2;

#ifndef RIG_N_SERVOS
#define RIG_N_SERVOS 2
#endif
#ifndef RIG_N_COILS
#define RIG_N_COILS 1
#endif
static_assert(RIG_N_SERVOS >= 0 && RIG_N_SERVOS <= BOARD_MAX_SERVOS,
              "RIG_N_SERVOS: more servos than this board's pins allow (BOARD_MAX_SERVOS)");
static_assert(RIG_N_COILS >= 1 && RIG_N_COILS <= BOARD_MAX_COILS,
              "RIG_N_COILS: 1 .. the coil channels this board's pins allow (BOARD_MAX_COILS)");
#if defined(__AVR__)
constexpr int SERVO_CAP = RIG_N_SERVOS > 2 ? RIG_N_SERVOS : 2;  // SET/ack address servos 1, 2
constexpr int COIL_CAP = RIG_N_COILS;
#else
constexpr int SERVO_CAP = PROTOCOL_MAX_SERVOS;  // host tests: any count up to the protocol's
constexpr int COIL_CAP = PROTOCOL_MAX_COILS;
#endif

enum class ResetCause : uint8_t { Power, External, Watchdog, Brownout, Software };
const char* reset_cause_name(ResetCause cause);

const char* error_name(ErrorCode code);

struct Config {
  int32_t current_limit_ma = DEFAULT_CURRENT_LIMIT_MA;  // |I| accepted, mA (2000)
  int32_t slew_ma_per_ms = 20;             // 20 mA/ms = 20 A/s
  int32_t angle_min_ddeg = DEFAULT_ANGLE_MIN_DDEG;      // 0.0 deg
  int32_t angle_max_ddeg = DEFAULT_ANGLE_MAX_DDEG;      // 180.0 deg
  int32_t angle_init_ddeg = 900;           // 90.0 deg (Servo library centre)
  uint32_t watchdog_ms = 250;              // no OK-answered command this long -> trip
  int32_t current_cont_ma = 1600;          // continuous coil rating, mA (Setups 2/3 hold 1.5 A)
  int64_t thermal_budget = 4000000000LL;   // 4 A^2 s above the continuous rating
  int64_t thermal_release = 2000000000LL;  // trip clears at 50 % of the budget
  int32_t n_servos = DEFAULT_N_SERVOS;      // servo channels driven (<= SERVO_CAP)
  int32_t n_coils = DEFAULT_N_COILS;        // coil channels driven, each its own I^2 t (<= COIL_CAP)
};

uint16_t crc16(const uint8_t* data, size_t n);

// Thermal state kept across a reset in RAM the C runtime does not clear (.noinit on AVR):
// an external (DTR), watchdog or software reset must not hand a hot coil a fresh I^2 t
// budget. The checksum tells a valid copy from power-on garbage; without a valid copy the
// core assumes the budget is used up, so the coil cools down (0.78 s at the defaults) before
// any non-zero current is accepted. Time spent in reset is not credited as cooling.
struct Retained {
  uint32_t magic;
  int64_t used[COIL_CAP];     // mA^2 ms, per coil channel
  uint8_t thermal[COIL_CAP];  // trip active, per coil channel
  uint16_t check;             // crc16 over the bytes above
};

class Core {
 public:
  explicit Core(const Config& cfg = Config());

  // Boot: reset every state and queue the READY banner. With `retained` (the firmware always
  // passes its .noinit copy) the I^2 t state is restored from it when its checksum holds,
  // else the budget is taken as used up; nullptr is a known-cold coil (host tests).
  void begin(uint32_t now_ms, ResetCause cause, const Retained* retained = nullptr);
  // Copy the thermal state out for the next boot (call after every tick and line).
  void retain(Retained* out) const;
  // Advance time: watchdog, slew limiter, I^2 t. Call at least every few ms.
  void tick(uint32_t now_ms);
  // One received byte; a complete line is handled at the time of the last tick().
  void feed_byte(uint8_t b);

  const char* output() const { return tx_; }
  size_t output_len() const { return tx_len_; }
  void clear_output() { tx_len_ = 0; tx_[0] = '\0'; }

  // coil channel ch (1..n_coils; default 1): applied (after all limits) and set-point
  int32_t current_ma(int ch = 1) const { return coil(ch).actual_ma; }
  int32_t target_ma(int ch = 1) const { return coil(ch).target_ma; }
  int32_t angle_ddeg(int idx) const {  // servo idx 1..n_servos
    return angle_[idx >= 1 && idx <= SERVO_CAP ? idx - 1 : 0];
  }
  int n_servos() const { return cfg_.n_servos; }
  int n_coils() const { return cfg_.n_coils; }
  bool enabled() const { return enabled_; }
  bool watchdog_tripped() const { return wdt_; }
  bool thermal_tripped(int ch = 1) const { return coil(ch).thermal; }
  bool any_thermal() const;
  int64_t thermal_used(int ch = 1) const { return coil(ch).used; }
  uint8_t flags() const;
  uint32_t uptime_ms() const { return now_ms_ - boot_ms_; }

 private:
  struct Line;  // an output line being built
  struct Coil {   // one coil channel: set-point, slew, I^2 t
    int32_t target_ma = 0, actual_ma = 0;
    int64_t used = 0;  // mA^2 ms above the continuous rating
    bool thermal = false;
  };
  const Coil& coil(int ch) const { return coils_[ch >= 1 && ch <= COIL_CAP ? ch - 1 : 0]; }
  int64_t max_used() const;
  void tick_coil(int ch, uint32_t dt);

  void handle_line();
  void dispatch(int32_t seq, const char* verb, int nargs, char* const* args);
  int32_t bound(const Bound& b) const;
  int64_t source_value(Source s) const;
  const char* source_text(Source s) const;
  bool may_drive(int32_t seq, int ch, int32_t ma);
  void force_zero();
  bool ok(int32_t seq, const Line* values);
  bool reply(int32_t seq, uint8_t reply_id);
  bool emit(const Line& line);
  void emit_err(int32_t seq, ErrorCode code);

  Config cfg_;
  ResetCause cause_ = ResetCause::Power;
  uint32_t boot_ms_ = 0, now_ms_ = 0, last_tick_ms_ = 0, last_ok_ms_ = 0;
  bool enabled_ = false, wdt_ = false;
  bool rx_error_ = false, tx_overflow_ = false;
  Coil coils_[COIL_CAP];
  int32_t angle_[SERVO_CAP];
  int sel_coil_ = 1, sel_servo_ = 1;  // the channel / first servo the last command addressed
  char rx_[RX_MAX + 1];
  size_t rx_len_ = 0;
  bool rx_overflow_ = false, rx_bad_char_ = false;
  int frame_errors_ = 0;  // replies about damaged lines since the last tick
  char tx_[TX_CAP + 1];
  size_t tx_len_ = 0;
};

}  // namespace rig
