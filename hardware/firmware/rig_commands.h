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
  VERB_COUNT
};
enum Limit : uint8_t { LIM_NONE, LIM_CURRENT_LIMIT_A, LIM_ANGLE_MIN_DEG, LIM_ANGLE_MAX_DEG };
enum ArgKind : uint8_t { ARG_FIXED, ARG_INDEX };
enum ReplyId : uint8_t { REPLY_NONE, REPLY_ACK, REPLY_HELLO, REPLY_STATUS };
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
};

// A range end: a limit (times sign) or, with LIM_NONE, the constant.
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
constexpr int MAX_ARGS = 3;
struct CommandSpec {
  const char* verb;
  uint8_t first_arg;    // its arguments are ARGS[first_arg .. first_arg + nargs)
  uint8_t nargs;
  bool needs_enable;    // ERR 5 while disabled
  int8_t current_arg;   // the argument setting the coil current (-1: none): ERR 6 if
                        // non-zero during a thermal trip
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

constexpr ArgSpec ARGS[] RIG_FLASH = {
    {ARG_FIXED, 3, {LIM_CURRENT_LIMIT_A, -1, 0}, {LIM_CURRENT_LIMIT_A, 1, 0}},  // SETI current_a
    {ARG_INDEX, 0, {LIM_NONE, 1, 1}, {LIM_NONE, 1, 2}},  // SETA idx
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SETA angle_deg
    {ARG_FIXED, 3, {LIM_CURRENT_LIMIT_A, -1, 0}, {LIM_CURRENT_LIMIT_A, 1, 0}},  // SET current_a
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SET angle1_deg
    {ARG_FIXED, 1, {LIM_ANGLE_MIN_DEG, 1, 0}, {LIM_ANGLE_MAX_DEG, 1, 0}},  // SET angle2_deg
};

constexpr CommandSpec COMMANDS[VERB_COUNT] RIG_FLASH = {
    {"HELLO", 0, 0, false, -1, REPLY_HELLO},
    {"ENABLE", 0, 0, false, -1, REPLY_NONE},
    {"DISABLE", 0, 0, false, -1, REPLY_NONE},
    {"SETI", 0, 1, true, 0, REPLY_ACK},
    {"SETA", 1, 2, true, -1, REPLY_ACK},
    {"SET", 3, 3, true, 0, REPLY_ACK},
    {"ZERO", 6, 0, false, -1, REPLY_ACK},
    {"PING", 6, 0, false, -1, REPLY_NONE},
    {"STATUS", 6, 0, false, -1, REPLY_STATUS},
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
constexpr ReplySpec REPLIES[] RIG_FLASH = {
    {nullptr, 0},
    {ACK_FIELDS, 4},
    {HELLO_FIELDS, 6},
    {STATUS_FIELDS, 9},
};

}  // namespace rig
