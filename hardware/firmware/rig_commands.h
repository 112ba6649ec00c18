// rig_commands.h: the firmware's command table. GENERATED from hardware/commands.py by
// `python -m hardware.commands --write`; do not edit (tests/hardware/test_hw_commands.py
// checks that this file equals a fresh generation). C++11, no heap.
#pragma once

#include <stdint.h>

// The tables live in flash on the AVR (RAM is 2 kB there): read them with rig::flash().
#if defined(__AVR__)
#include <avr/pgmspace.h>
#include <string.h>
#define RIG_FLASH PROGMEM
#else
#define RIG_FLASH
#endif

namespace rig {

// A copy of a table entry (from flash on the AVR).
template <class T>
T flash(const T& entry) {
#if defined(__AVR__)
  T out;
  memcpy_P(&out, &entry, sizeof out);
  return out;
#else
  return entry;
#endif
}

enum ErrorCode : uint8_t {
  ERR_BAD_CHECKSUM = 1,
  ERR_UNKNOWN_COMMAND = 2,
  ERR_BAD_ARGUMENT = 3,
  ERR_OUT_OF_RANGE = 4,
  ERR_NOT_ENABLED = 5,
  ERR_THERMAL_LIMIT = 6,
  ERR_LINE_TOO_LONG = 7,
  ERR_BAD_FRAME = 8,
};

constexpr const char* ERROR_NAMES[] RIG_FLASH = {
    "",
    "BAD_CHECKSUM",
    "UNKNOWN_COMMAND",
    "BAD_ARGUMENT",
    "OUT_OF_RANGE",
    "NOT_ENABLED",
    "THERMAL_LIMIT",
    "LINE_TOO_LONG",
    "BAD_FRAME",
};

enum Flag : uint8_t {
  FLAG_WDT = 1,  // command watchdog tripped (latched until ENABLE)
  FLAG_THERMAL = 2,  // I^2 t budget exhausted (until it cools to the release level)
  FLAG_RX_ERROR = 4,  // a framing/checksum error since the last STATUS
  FLAG_TX_OVERFLOW = 8,  // an output line was dropped since the last STATUS
};

// Default limits, in the firmware's units (rig::Config starts from them).
constexpr int32_t DEFAULT_CURRENT_LIMIT_MA = 2000;
constexpr int32_t DEFAULT_ANGLE_MIN_DDEG = 0;
constexpr int32_t DEFAULT_ANGLE_MAX_DDEG = 1800;
constexpr int32_t DEFAULT_N_SERVOS = 2;
constexpr int32_t DEFAULT_N_COILS = 1;

// Channels the protocol addresses at most, and those the board's pins allow.
constexpr int PROTOCOL_MAX_SERVOS = 8;
constexpr int PROTOCOL_MAX_COILS = 8;
#if defined(__AVR_ATmega328P__)
#define RIG_BOARD_NAME "uno"  // coil PWM 3, 5, 6, 11 (Timer2/Timer0; the Servo library takes Timer1, so 9 and 10 lose PWM), DIR 4, 2, 8, 12, EN 7; servos 9, 10, A0-A5
constexpr int BOARD_MAX_SERVOS = 8;
constexpr int BOARD_MAX_COILS = 4;
#elif defined(__AVR_ATmega2560__)
#define RIG_BOARD_NAME "mega2560"  // coil PWM 3, 5, 6, 2, 8, 9, 10, 11 (the Servo library takes Timer5), DIR 4, 22-28, EN 7; servos 30-37
constexpr int BOARD_MAX_SERVOS = 8;
constexpr int BOARD_MAX_COILS = 8;
#else
#define RIG_BOARD_NAME "host"  // none (the host build of the unit tests)
constexpr int BOARD_MAX_SERVOS = 8;
constexpr int BOARD_MAX_COILS = 8;
#endif

enum Verb : uint8_t {
  VERB_HELLO,
  VERB_ENABLE,
  VERB_DISABLE,
  VERB_SETI,
  VERB_SETA,
  VERB_SET,
  VERB_ZERO,
  VERB_PING,
  VERB_STATUS,
  VERB_CAPS,
  VERB_SETC,
  VERB_SETV,
  VERB_STATC,
  VERB_COUNT
};
enum Limit : uint8_t { LIM_NONE, LIM_CURRENT_LIMIT_A, LIM_ANGLE_MIN_DEG, LIM_ANGLE_MAX_DEG, LIM_N_SERVOS, LIM_N_COILS };
enum ArgKind : uint8_t { ARG_FIXED, ARG_INDEX };
enum ReplyId : uint8_t { REPLY_NONE, REPLY_ACK, REPLY_HELLO, REPLY_STATUS, REPLY_COIL, REPLY_SERVOS, REPLY_COILSTATUS, REPLY_CAPS };
enum FieldKind : uint8_t { FIELD_TEXT, FIELD_INT, FIELD_FLAG, FIELD_FIXED };
enum Source : uint8_t {
  SRC_ACTUAL_MA,
  SRC_TARGET_MA,
  SRC_ANGLE1_DDEG,
  SRC_ANGLE2_DDEG,
  SRC_FW_NAME,
  SRC_FW_VERSION,
  SRC_PROTOCOL,
  SRC_CURRENT_LIMIT_MA,
  SRC_SLEW_MA_PER_S,
  SRC_WATCHDOG_MS,
  SRC_ENABLED,
  SRC_WDT,
  SRC_THERM_PERMILLE,
  SRC_FLAGS,
  SRC_UPTIME_MS,
  SRC_SEL_COIL,
  SRC_COIL_ACTUAL_MA,
  SRC_COIL_TARGET_MA,
  SRC_SEL_SERVO,
  SRC_SERVO_A_DDEG,
  SRC_SERVO_B_DDEG,
  SRC_SERVO_C_DDEG,
  SRC_COIL_THERM_PERMILLE,
  SRC_COIL_THERMAL,
  SRC_BOARD,
  SRC_N_SERVOS,
  SRC_N_COILS,
  SRC_BOARD_MAX_SERVOS,
  SRC_BOARD_MAX_COILS,
};

// A range end: sign * limit + value, or with LIM_NONE the value.
struct Bound {
  uint8_t limit;  // Limit
  int8_t sign;
  int16_t value;
};
struct ArgSpec {
  uint8_t kind;      // ArgKind
  uint8_t decimals;  // ARG_FIXED: held in units of 10^-decimals
  Bound lo, hi;      // inclusive, in those units
};
constexpr int MAX_ARGS = 4;
struct CommandSpec {
  const char* verb;
  uint8_t first_arg;    // its arguments are ARGS[first_arg .. first_arg + nargs)
  uint8_t nargs;
  bool needs_enable;    // ERR 5 while disabled
  int8_t current_arg;   // the argument setting the coil current (-1: none): ERR 6 if
                        // non-zero during that coil's thermal trip
  int8_t channel_arg;   // the argument naming that coil channel (-1: channel 1)
  uint8_t reply;        // ReplyId
};
struct FieldSpec {
  const char* key;  // "key=" before the value, "" for none
  uint8_t kind;     // FieldKind
  uint8_t decimals;
  uint8_t source;   // Source
};
struct ReplySpec {
  const FieldSpec* fields;
  uint8_t n;
};

// A limit's value in the firmware's units (C: rig::Config).
template <class C>
int32_t limit_value(const C& cfg, uint8_t which) {
  switch ((Limit)which) {
    case LIM_CURRENT_LIMIT_A: return cfg.current_limit_ma;
    case LIM_ANGLE_MIN_DEG: return cfg.angle_min_ddeg;
    case LIM_ANGLE_MAX_DEG: return cfg.angle_max_ddeg;
    case LIM_N_SERVOS: return cfg.n_servos;
    case LIM_N_COILS: return cfg.n_coils;
    case LIM_NONE: break;
  }
  return 0;
}

// Index of each argument in its command's parsed values.
constexpr int SETI_ARG_CURRENT_A = 0;
constexpr int SETA_ARG_IDX = 0;
constexpr int SETA_ARG_ANGLE_DEG = 1;
constexpr int SET_ARG_CURRENT_A = 0;
constexpr int SET_ARG_ANGLE1_DEG = 1;
constexpr int SET_ARG_ANGLE2_DEG = 2;
constexpr int SETC_ARG_CHANNEL = 0;
constexpr int SETC_ARG_CURRENT_A = 1;
constexpr int SETV_ARG_FIRST = 0;
constexpr int SETV_ARG_ANGLE_A_DEG = 1;
constexpr int SETV_ARG_ANGLE_B_DEG = 2;
constexpr int SETV_ARG_ANGLE_C_DEG = 3;
constexpr int STATC_ARG_CHANNEL = 0;

constexpr ArgSpec ARGS[] RIG_FLASH = {
    {ARG_FIXED, 3, {LIM_CURRENT_LIMIT_A, -1, 0}, {LIM_CURRENT_LIMIT_A, 1, 0}},  // SETI current_a
    {ARG_INDEX, 0, {LIM_NONE, 1, 1}, {LIM_N_SERVOS, 1, 0}},  // SETA idx
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SETA angle_deg
    {ARG_FIXED, 3, {LIM_CURRENT_LIMIT_A, -1, 0}, {LIM_CURRENT_LIMIT_A, 1, 0}},  // SET current_a
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SET angle1_deg
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SET angle2_deg
    {ARG_INDEX, 0, {LIM_NONE, 1, 1}, {LIM_N_COILS, 1, 0}},  // SETC channel
    {ARG_FIXED, 3, {LIM_CURRENT_LIMIT_A, -1, 0}, {LIM_CURRENT_LIMIT_A, 1, 0}},  // SETC current_a
    {ARG_INDEX, 0, {LIM_NONE, 1, 1}, {LIM_N_SERVOS, 1, -2}},  // SETV first
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SETV angle_a_deg
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SETV angle_b_deg
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SETV angle_c_deg
    {ARG_INDEX, 0, {LIM_NONE, 1, 1}, {LIM_N_COILS, 1, 0}},  // STATC channel
};

constexpr CommandSpec COMMANDS[VERB_COUNT] RIG_FLASH = {
    {"HELLO", 0, 0, false, -1, -1, REPLY_HELLO},
    {"ENABLE", 0, 0, false, -1, -1, REPLY_NONE},
    {"DISABLE", 0, 0, false, -1, -1, REPLY_NONE},
    {"SETI", 0, 1, true, 0, -1, REPLY_ACK},
    {"SETA", 1, 2, true, -1, -1, REPLY_ACK},
    {"SET", 3, 3, true, 0, -1, REPLY_ACK},
    {"ZERO", 6, 0, false, -1, -1, REPLY_ACK},
    {"PING", 6, 0, false, -1, -1, REPLY_NONE},
    {"STATUS", 6, 0, false, -1, -1, REPLY_STATUS},
    {"CAPS", 6, 0, false, -1, -1, REPLY_CAPS},
    {"SETC", 6, 2, true, 1, 0, REPLY_COIL},
    {"SETV", 8, 4, true, -1, -1, REPLY_SERVOS},
    {"STATC", 12, 1, false, -1, -1, REPLY_COILSTATUS},
};

constexpr FieldSpec ACK_FIELDS[] RIG_FLASH = {
    {"", FIELD_FIXED, 3, SRC_ACTUAL_MA},
    {"", FIELD_FIXED, 3, SRC_TARGET_MA},
    {"", FIELD_FIXED, 1, SRC_ANGLE1_DDEG},
    {"", FIELD_FIXED, 1, SRC_ANGLE2_DDEG},
};
constexpr FieldSpec HELLO_FIELDS[] RIG_FLASH = {
    {"", FIELD_TEXT, 0, SRC_FW_NAME},
    {"", FIELD_TEXT, 0, SRC_FW_VERSION},
    {"proto", FIELD_INT, 0, SRC_PROTOCOL},
    {"imax", FIELD_FIXED, 3, SRC_CURRENT_LIMIT_MA},
    {"slew", FIELD_FIXED, 3, SRC_SLEW_MA_PER_S},
    {"wdt_ms", FIELD_INT, 0, SRC_WATCHDOG_MS},
};
constexpr FieldSpec STATUS_FIELDS[] RIG_FLASH = {
    {"i", FIELD_FIXED, 3, SRC_ACTUAL_MA},
    {"it", FIELD_FIXED, 3, SRC_TARGET_MA},
    {"a1", FIELD_FIXED, 1, SRC_ANGLE1_DDEG},
    {"a2", FIELD_FIXED, 1, SRC_ANGLE2_DDEG},
    {"en", FIELD_FLAG, 0, SRC_ENABLED},
    {"wdt", FIELD_FLAG, 0, SRC_WDT},
    {"therm", FIELD_FIXED, 3, SRC_THERM_PERMILLE},
    {"flags", FIELD_INT, 0, SRC_FLAGS},
    {"up", FIELD_INT, 0, SRC_UPTIME_MS},
};
constexpr FieldSpec COIL_FIELDS[] RIG_FLASH = {
    {"", FIELD_INT, 0, SRC_SEL_COIL},
    {"", FIELD_FIXED, 3, SRC_COIL_ACTUAL_MA},
    {"", FIELD_FIXED, 3, SRC_COIL_TARGET_MA},
};
constexpr FieldSpec SERVOS_FIELDS[] RIG_FLASH = {
    {"", FIELD_INT, 0, SRC_SEL_SERVO},
    {"", FIELD_FIXED, 1, SRC_SERVO_A_DDEG},
    {"", FIELD_FIXED, 1, SRC_SERVO_B_DDEG},
    {"", FIELD_FIXED, 1, SRC_SERVO_C_DDEG},
};
constexpr FieldSpec COILSTATUS_FIELDS[] RIG_FLASH = {
    {"c", FIELD_INT, 0, SRC_SEL_COIL},
    {"i", FIELD_FIXED, 3, SRC_COIL_ACTUAL_MA},
    {"it", FIELD_FIXED, 3, SRC_COIL_TARGET_MA},
    {"therm", FIELD_FIXED, 3, SRC_COIL_THERM_PERMILLE},
    {"trip", FIELD_FLAG, 0, SRC_COIL_THERMAL},
};
constexpr FieldSpec CAPS_FIELDS[] RIG_FLASH = {
    {"board", FIELD_TEXT, 0, SRC_BOARD},
    {"servos", FIELD_INT, 0, SRC_N_SERVOS},
    {"coils", FIELD_INT, 0, SRC_N_COILS},
    {"maxs", FIELD_INT, 0, SRC_BOARD_MAX_SERVOS},
    {"maxc", FIELD_INT, 0, SRC_BOARD_MAX_COILS},
};
constexpr ReplySpec REPLIES[] RIG_FLASH = {
    {nullptr, 0},
    {ACK_FIELDS, 4},
    {HELLO_FIELDS, 6},
    {STATUS_FIELDS, 9},
    {COIL_FIELDS, 3},
    {SERVOS_FIELDS, 4},
    {COILSTATUS_FIELDS, 5},
    {CAPS_FIELDS, 5},
};

}  // namespace rig
