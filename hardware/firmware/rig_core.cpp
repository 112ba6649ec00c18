// rig_core.cpp: see rig_core.h. Mirrors hardware/emulator_core.py line for line; both run
// hardware/testvectors/protocol_vectors.json.
#include "rig_core.h"

#include <string.h>

namespace rig {

namespace {

constexpr int32_t SAT = 999999999;  // fixed-point magnitudes saturate here (out of range)

bool is_digit(char c) { return c >= '0' && c <= '9'; }
bool is_hex_upper(char c) { return is_digit(c) || (c >= 'A' && c <= 'F'); }
int hex_value(char c) { return is_digit(c) ? c - '0' : c - 'A' + 10; }

// "[+-]digits[.digits]" -> integer in units of 10^-decimals; rounds half away from zero on
// the first dropped digit. Returns false if the token is not such a number.
bool parse_fixed(const char* tok, int decimals, int32_t* out) {
  bool neg = false;
  if (*tok == '+' || *tok == '-') {
    neg = *tok == '-';
    ++tok;
  }
  int32_t value = 0;
  int ndig = 0, nfrac = 0, dropped = 0;
  bool seen_dot = false, round_up = false;
  for (; *tok; ++tok) {
    char c = *tok;
    if (c == '.') {
      if (seen_dot) return false;
      seen_dot = true;
    } else if (is_digit(c)) {
      int d = c - '0';
      ++ndig;
      if (!seen_dot || nfrac < decimals) {
        value = value >= SAT / 10 ? SAT : value * 10 + d;
        if (seen_dot) ++nfrac;
      } else {
        if (dropped == 0) round_up = d >= 5;
        ++dropped;
      }
    } else {
      return false;
    }
  }
  if (ndig == 0) return false;
  while (nfrac < decimals) {
    value = value >= SAT / 10 ? SAT : value * 10;
    ++nfrac;
  }
  if (round_up && value < SAT) ++value;
  *out = neg ? -value : value;
  return true;
}

// 1..5 plain decimal digits.
bool parse_uint(const char* tok, size_t len, int32_t* out) {
  if (len < 1 || len > 5) return false;
  int32_t v = 0;
  for (size_t i = 0; i < len; ++i) {
    if (!is_digit(tok[i])) return false;
    v = v * 10 + (tok[i] - '0');
  }
  *out = v;
  return true;
}

}  // namespace

const char* reset_cause_name(ResetCause cause) {
  switch (cause) {
    case ResetCause::Power: return "power";
    case ResetCause::External: return "external";
    case ResetCause::Watchdog: return "watchdog";
    case ResetCause::Brownout: return "brownout";
    default: return "software";
  }
}

const char* error_name(ErrorCode code) {
  return flash(ERROR_NAMES[code >= 1 && code <= ERR_BAD_FRAME ? code : ERR_BAD_FRAME]);
}

uint16_t crc16(const uint8_t* data, size_t n) {
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < n; ++i) {
    crc ^= (uint16_t)((uint16_t)data[i] << 8);
    for (int b = 0; b < 8; ++b)
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

namespace {

constexpr uint32_t RETAINED_MAGIC = 0x464D5254UL;  // "FMRT"

// The checksum over the fields' bytes in a fixed order (no struct padding involved).
// (per coil channel: its sum, then its trip flag)
uint16_t retained_check(const Retained& r) {
  uint8_t b[4 + 9 * COIL_CAP];
  for (int i = 0; i < 4; ++i) b[i] = (uint8_t)(r.magic >> (8 * i));
  for (int c = 0; c < COIL_CAP; ++c) {
    uint64_t u = (uint64_t)r.used[c];
    for (int i = 0; i < 8; ++i) b[4 + 9 * c + i] = (uint8_t)(u >> (8 * i));
    b[4 + 9 * c + 8] = r.thermal[c];
  }
  return crc16(b, sizeof b);
}

}  // namespace

// A bounded text builder (no printf: AVR's has no 64-bit and costs flash).
struct Core::Line {
  char buf[LINE_MAX + 1];
  size_t len = 0;
  bool overflow = false;

  Line() { buf[0] = '\0'; }
  Line& ch(char c) {
    if (len < LINE_MAX) {
      buf[len++] = c;
      buf[len] = '\0';
    } else {
      overflow = true;
    }
    return *this;
  }
  Line& str(const char* s) {
    while (*s) ch(*s++);
    return *this;
  }
  Line& u64(uint64_t v) {
    char tmp[21];
    int n = 0;
    do {
      tmp[n++] = (char)('0' + v % 10);
      v /= 10;
    } while (v);
    while (n) ch(tmp[--n]);
    return *this;
  }
  Line& i64(int64_t v) {
    if (v < 0) {
      ch('-');
      return u64((uint64_t)(-v));
    }
    return u64((uint64_t)v);
  }
  // value in units of 10^-decimals printed as "[-]int.frac"
  Line& fixed(int64_t value, int decimals) {
    if (value < 0) ch('-');
    uint64_t mag = (uint64_t)(value < 0 ? -value : value);
    uint64_t scale = 1;
    for (int i = 0; i < decimals; ++i) scale *= 10;
    u64(mag / scale);
    ch('.');
    uint64_t frac = mag % scale;
    for (uint64_t s = scale / 10; s > 0; s /= 10) ch((char)('0' + (frac / s) % 10));
    return *this;
  }
};

Core::Core(const Config& cfg) : cfg_(cfg) {
  // a count beyond this build's arrays is clamped to them (the AVR build sizes them to
  // RIG_N_SERVOS / RIG_N_COILS, which the static_asserts hold within the board's pins)
  if (cfg_.n_servos < 0) cfg_.n_servos = 0;
  if (cfg_.n_servos > SERVO_CAP) cfg_.n_servos = SERVO_CAP;
  if (cfg_.n_coils < 1) cfg_.n_coils = 1;
  if (cfg_.n_coils > COIL_CAP) cfg_.n_coils = COIL_CAP;
  rx_[0] = '\0';
  tx_[0] = '\0';
  begin(0, ResetCause::Power);
  clear_output();
}

void Core::retain(Retained* out) const {
  out->magic = RETAINED_MAGIC;
  for (int c = 0; c < COIL_CAP; ++c) {
    out->used[c] = coils_[c].used;
    out->thermal[c] = coils_[c].thermal ? 1 : 0;
  }
  out->check = retained_check(*out);
}

void Core::begin(uint32_t now_ms, ResetCause cause, const Retained* retained) {
  cause_ = cause;
  boot_ms_ = now_ms_ = last_tick_ms_ = last_ok_ms_ = now_ms;
  enabled_ = wdt_ = false;
  rx_error_ = tx_overflow_ = false;
  for (int i = 0; i < SERVO_CAP; ++i) angle_[i] = cfg_.angle_init_ddeg;
  for (int c = 0; c < COIL_CAP; ++c) coils_[c] = Coil();
  sel_coil_ = sel_servo_ = 1;
  if (retained) {
    bool valid = retained->magic == RETAINED_MAGIC && retained->check == retained_check(*retained);
    for (int c = 0; c < COIL_CAP; ++c) {
      valid = valid && retained->used[c] >= 0 && retained->used[c] <= cfg_.thermal_budget &&
              retained->thermal[c] <= 1;
    }
    for (int c = 0; c < cfg_.n_coils; ++c) {
      if (valid) {
        coils_[c].used = retained->used[c];
        coils_[c].thermal = retained->thermal[c] != 0;
      } else {  // unknown (power-on garbage): assume a hot coil and let it cool down
        coils_[c].used = cfg_.thermal_budget;
        coils_[c].thermal = true;
      }
    }
  }
  rx_len_ = 0;
  rx_overflow_ = rx_bad_char_ = false;
  frame_errors_ = 0;
  clear_output();
  Line l;
  l.str("READY ").str(FW_NAME).ch(' ').str(FW_VERSION).str(" proto=").i64(PROTOCOL_VERSION);
  l.str(" reset=").str(reset_cause_name(cause));
  l.str(" therm=").fixed(max_used() * 1000 / cfg_.thermal_budget, 3);  // the hottest coil
  emit(l);
}

bool Core::any_thermal() const {
  for (int c = 0; c < cfg_.n_coils; ++c) {
    if (coils_[c].thermal) return true;
  }
  return false;
}

int64_t Core::max_used() const {
  int64_t m = 0;
  for (int c = 0; c < cfg_.n_coils; ++c) {
    if (coils_[c].used > m) m = coils_[c].used;
  }
  return m;
}

uint8_t Core::flags() const {
  return (uint8_t)((wdt_ ? FLAG_WDT : 0) | (any_thermal() ? FLAG_THERMAL : 0) |
                   (rx_error_ ? FLAG_RX_ERROR : 0) | (tx_overflow_ ? FLAG_TX_OVERFLOW : 0));
}

void Core::force_zero() {  // every coil channel
  for (int c = 0; c < COIL_CAP; ++c) coils_[c].target_ma = coils_[c].actual_ma = 0;
}

void Core::tick(uint32_t now_ms) {
  uint32_t dt = now_ms - last_tick_ms_;  // unsigned: correct across the 49-day wrap
  last_tick_ms_ = now_ms_ = now_ms;
  frame_errors_ = 0;
  // Watchdog first, so a long gap never slews the coil up before it trips.
  if (enabled_ && (uint32_t)(now_ms - last_ok_ms_) >= cfg_.watchdog_ms) {
    enabled_ = false;
    wdt_ = true;
    force_zero();
    Line l;
    emit(l.str("! WDT"));
  }
  if (!enabled_) force_zero();
  for (int ch = 1; ch <= cfg_.n_coils; ++ch) tick_coil(ch, dt);
}

// One coil channel's slew limiter and I^2 t budget (each channel its own).
void Core::tick_coil(int ch, uint32_t dt) {
  Coil& k = coils_[ch - 1];
  int64_t step = (int64_t)cfg_.slew_ma_per_ms * dt;
  if (k.actual_ma < k.target_ma) {
    int64_t v = (int64_t)k.actual_ma + step;
    k.actual_ma = v > k.target_ma ? k.target_ma : (int32_t)v;
  } else if (k.actual_ma > k.target_ma) {
    int64_t v = (int64_t)k.actual_ma - step;
    k.actual_ma = v < k.target_ma ? k.target_ma : (int32_t)v;
  }
  // I^2 t with the value at the end of the interval (overestimates while ramping up).
  int64_t i2 = (int64_t)k.actual_ma * k.actual_ma;
  int64_t c2 = (int64_t)cfg_.current_cont_ma * cfg_.current_cont_ma;
  k.used += (i2 - c2) * (int64_t)dt;
  if (k.used < 0) k.used = 0;
  if (!k.thermal && k.used >= cfg_.thermal_budget) {
    k.used = cfg_.thermal_budget;
    k.thermal = true;
    k.target_ma = k.actual_ma = 0;  // this channel only
    Line l;
    l.str("! THERMAL");
    if (ch > 1) l.ch(' ').i64(ch);  // coil 1's event keeps protocol 3's bytes
    emit(l);
  } else if (k.thermal) {
    if (k.used > cfg_.thermal_budget) k.used = cfg_.thermal_budget;
    if (k.used <= cfg_.thermal_release) k.thermal = false;
  }
}

void Core::feed_byte(uint8_t b) {
  if (b == '\r') return;  // ignored anywhere, so CRLF terminals work
  if (b == '\n') {
    if (rx_overflow_) {
      rx_error_ = true;
      emit_err(-1, ERR_LINE_TOO_LONG);
    } else if (rx_len_ > 0) {
      rx_[rx_len_] = '\0';
      handle_line();
    }
    rx_len_ = 0;
    rx_overflow_ = rx_bad_char_ = false;
    return;
  }
  if (rx_overflow_) return;
  if (rx_len_ >= RX_MAX) {
    rx_overflow_ = true;  // drop the rest of this line; resynchronise at the next '\n'
    return;
  }
  if (b < 0x20 || b > 0x7E) rx_bad_char_ = true;
  rx_[rx_len_++] = (char)b;
}

void Core::handle_line() {
  // The seq is echoed whenever the line starts with one, even if the rest is bad, so the
  // host can retry at once instead of waiting for its timeout.
  int32_t seq = -1;
  const char* sp = (const char*)memchr(rx_, ' ', rx_len_);
  if (sp && sp > rx_) {
    int32_t v;
    if (parse_uint(rx_, (size_t)(sp - rx_), &v) && v <= 65535) seq = v;
  }
  size_t n = rx_len_;
  bool framed = !rx_bad_char_ && n >= TRAILER && rx_[n - TRAILER] == '*';
  uint16_t want = 0;
  size_t len = 0;  // the length the sender framed
  for (size_t i = n - TRAILER + 1; framed && i < n; ++i) {
    framed = is_hex_upper(rx_[i]);
    uint16_t d = framed ? (uint16_t)hex_value(rx_[i]) : 0;
    if (i < n - CRC_DIGITS) {
      len = len * 16 + d;
    } else {
      want = (uint16_t)(want * 16 + d);
    }
  }
  if (!framed) {
    rx_error_ = true;
    emit_err(seq, ERR_BAD_FRAME);
    return;
  }
  // the length first: a deleted or inserted byte never passes, whatever the CRC says
  if (len != n - TRAILER || crc16((const uint8_t*)rx_, n - CRC_DIGITS) != want) {
    rx_error_ = true;
    emit_err(seq, ERR_BAD_CHECKSUM);
    return;
  }
  if (seq < 0) {
    rx_error_ = true;
    emit_err(-1, ERR_BAD_FRAME);
    return;
  }
  // Tokenise the body in place on spaces (runs of spaces count as one).
  rx_[n - TRAILER] = '\0';
  char* tokens[MAX_TOKENS];
  int ntok = 0, extra = 0;
  char* p = rx_;
  while (*p) {
    while (*p == ' ') *p++ = '\0';
    if (!*p) break;
    if (ntok < MAX_TOKENS) {
      tokens[ntok++] = p;
    } else {
      ++extra;
    }
    while (*p && *p != ' ') ++p;
  }
  if (ntok < 2) {
    emit_err(seq, ERR_UNKNOWN_COMMAND);
    return;
  }
  // Too many tokens can only be a bad argument count; pass an impossible count.
  dispatch(seq, tokens[1], extra ? 99 : ntok - 2, tokens + 2);
}

bool Core::may_drive(int32_t seq, int ch, int32_t ma) {
  if (!enabled_) {
    emit_err(seq, ERR_NOT_ENABLED);
    return false;
  }
  if (coil(ch).thermal && ma != 0) {
    emit_err(seq, ERR_THERMAL_LIMIT);
    return false;
  }
  return true;
}

int32_t Core::bound(const Bound& b) const {
  return b.limit == LIM_NONE ? b.value : b.sign * limit_value(cfg_, b.limit) + b.value;
}

// Every value a reply reports (rig_commands.h's Source), in the core's units.
int64_t Core::source_value(Source s) const {
  switch (s) {
    case SRC_FW_NAME:
    case SRC_FW_VERSION: return 0;  // text: source_text
    case SRC_PROTOCOL: return PROTOCOL_VERSION;
    case SRC_CURRENT_LIMIT_MA: return cfg_.current_limit_ma;
    case SRC_SLEW_MA_PER_S: return (int64_t)cfg_.slew_ma_per_ms * 1000;
    case SRC_WATCHDOG_MS: return cfg_.watchdog_ms;
    case SRC_ACTUAL_MA: return coils_[0].actual_ma;
    case SRC_TARGET_MA: return coils_[0].target_ma;
    case SRC_ANGLE1_DDEG: return angle_[0];
    case SRC_ANGLE2_DDEG: return angle_[1];
    case SRC_ENABLED: return enabled_ ? 1 : 0;
    case SRC_WDT: return wdt_ ? 1 : 0;
    case SRC_THERM_PERMILLE: return coils_[0].used * 1000 / cfg_.thermal_budget;
    case SRC_FLAGS: return flags();
    case SRC_UPTIME_MS: return uptime_ms();
    case SRC_SEL_COIL: return sel_coil_;
    case SRC_COIL_ACTUAL_MA: return coil(sel_coil_).actual_ma;
    case SRC_COIL_TARGET_MA: return coil(sel_coil_).target_ma;
    case SRC_SEL_SERVO: return sel_servo_;
    case SRC_SERVO_A_DDEG: return angle_ddeg(sel_servo_);
    case SRC_SERVO_B_DDEG: return angle_ddeg(sel_servo_ + 1);
    case SRC_SERVO_C_DDEG: return angle_ddeg(sel_servo_ + 2);
    case SRC_COIL_THERM_PERMILLE: return coil(sel_coil_).used * 1000 / cfg_.thermal_budget;
    case SRC_COIL_THERMAL: return coil(sel_coil_).thermal ? 1 : 0;
    case SRC_BOARD: return 0;  // text: source_text
    case SRC_N_SERVOS: return cfg_.n_servos;
    case SRC_N_COILS: return cfg_.n_coils;
    case SRC_BOARD_MAX_SERVOS: return BOARD_MAX_SERVOS;
    case SRC_BOARD_MAX_COILS: return BOARD_MAX_COILS;
  }
  return 0;
}

const char* Core::source_text(Source s) const {
  return s == SRC_FW_NAME ? FW_NAME : s == SRC_BOARD ? RIG_BOARD_NAME : FW_VERSION;
}

// Look-up, argument count, parsing and ranges come from the generated table (rig_commands.h);
// what each command does is the switch below.
void Core::dispatch(int32_t seq, const char* verb, int nargs, char* const* args) {
  int v = -1;
  for (int i = 0; i < VERB_COUNT; ++i) {
    if (strcmp(verb, flash(COMMANDS[i]).verb) == 0) v = i;
  }
  if (v < 0) {
    emit_err(seq, ERR_UNKNOWN_COMMAND);
    return;
  }
  const CommandSpec cmd = flash(COMMANDS[v]);
  if (nargs != cmd.nargs) {
    emit_err(seq, ERR_BAD_ARGUMENT);
    return;
  }
  int32_t val[MAX_ARGS] = {0};
  for (int i = 0; i < nargs; ++i) {
    const ArgSpec a = flash(ARGS[cmd.first_arg + i]);
    bool good = a.kind == ARG_INDEX ? parse_uint(args[i], strlen(args[i]), &val[i])
                                    : parse_fixed(args[i], a.decimals, &val[i]);
    if (!good) {
      emit_err(seq, ERR_BAD_ARGUMENT);
      return;
    }
  }
  for (int i = 0; i < nargs; ++i) {
    const ArgSpec a = flash(ARGS[cmd.first_arg + i]);
    if (val[i] < bound(a.lo) || val[i] > bound(a.hi)) {
      emit_err(seq, ERR_OUT_OF_RANGE);
      return;
    }
  }
  int ch = cmd.channel_arg >= 0 ? val[cmd.channel_arg] : 1;
  if (cmd.needs_enable && !may_drive(seq, ch, cmd.current_arg >= 0 ? val[cmd.current_arg] : 0)) {
    return;
  }
  switch ((Verb)v) {
    case VERB_HELLO:
    case VERB_PING:
    case VERB_STATUS:
      break;
    case VERB_ENABLE:
      enabled_ = true;
      wdt_ = false;
      break;
    case VERB_DISABLE:
      enabled_ = false;
      force_zero();
      break;
    case VERB_ZERO:  // always allowed, immediate (not slewed), servos hold
      force_zero();
      break;
    case VERB_SETI:
      coils_[0].target_ma = val[SETI_ARG_CURRENT_A];
      break;
    case VERB_SETA:
      angle_[val[SETA_ARG_IDX] - 1] = val[SETA_ARG_ANGLE_DEG];
      break;
    case VERB_SET:
      coils_[0].target_ma = val[SET_ARG_CURRENT_A];
      angle_[0] = val[SET_ARG_ANGLE1_DEG];
      angle_[1] = val[SET_ARG_ANGLE2_DEG];
      break;
    case VERB_CAPS:
      break;
    case VERB_SETC:
      sel_coil_ = val[SETC_ARG_CHANNEL];
      coils_[sel_coil_ - 1].target_ma = val[SETC_ARG_CURRENT_A];
      break;
    case VERB_SETV:
      sel_servo_ = val[SETV_ARG_FIRST];
      angle_[sel_servo_ - 1] = val[SETV_ARG_ANGLE_A_DEG];
      angle_[sel_servo_] = val[SETV_ARG_ANGLE_B_DEG];
      angle_[sel_servo_ + 1] = val[SETV_ARG_ANGLE_C_DEG];
      break;
    case VERB_STATC:
      sel_coil_ = val[STATC_ARG_CHANNEL];
      break;
    case VERB_COUNT:
      return;
  }
  bool sent = reply(seq, cmd.reply);
  if (v == VERB_STATUS && sent) {  // reported once, then cleared; a dropped STATUS reported nothing
    rx_error_ = false;
    tx_overflow_ = false;
  }
}

bool Core::ok(int32_t seq, const Line* values) {
  last_ok_ms_ = now_ms_;  // only executed commands feed the watchdog
  Line l;
  l.i64(seq).str(" OK");
  if (values) l.ch(' ').str(values->buf);
  return emit(l);
}

// "<seq> OK" and the reply's fields as the table lays them out.
bool Core::reply(int32_t seq, uint8_t reply_id) {
  const ReplySpec r = flash(REPLIES[reply_id]);
  Line l;
  for (uint8_t i = 0; i < r.n; ++i) {
    const FieldSpec f = flash(r.fields[i]);
    if (i) l.ch(' ');
    if (f.key[0]) l.str(f.key).ch('=');
    Source src = (Source)f.source;
    if (f.kind == FIELD_TEXT) {
      l.str(source_text(src));
    } else if (f.kind == FIELD_FIXED) {
      l.fixed(source_value(src), f.decimals);
    } else {
      l.i64(source_value(src));
    }
  }
  return ok(seq, r.n ? &l : nullptr);
}

void Core::emit_err(int32_t seq, ErrorCode code) {
  if (code == ERR_BAD_CHECKSUM || code == ERR_LINE_TOO_LONG || code == ERR_BAD_FRAME) {
    if (frame_errors_ >= FRAME_ERRORS_PER_TICK) return;  // a flood: stay quiet until the tick
    ++frame_errors_;
  }
  Line l;
  if (seq < 0) {
    l.ch('!');
  } else {
    l.i64(seq);
  }
  l.str(" ERR ").u64(code).ch(' ').str(error_name(code));
  emit(l);
}

bool Core::emit(const Line& line) {
  static const char hex[] = "0123456789ABCDEF";
  size_t need = line.len + TRAILER + 1;  // "*LLXXXX\n"
  if (line.overflow || tx_len_ + need > TX_CAP) {
    tx_overflow_ = true;  // drop the whole line, never half of one
    return false;
  }
  char* out = tx_ + tx_len_;
  memcpy(out, line.buf, line.len);
  size_t k = line.len;
  out[k++] = '*';
  out[k++] = hex[(line.len >> 4) & 0x0F];  // LINE_MAX (120) fits in two digits
  out[k++] = hex[line.len & 0x0F];
  uint16_t crc = crc16((const uint8_t*)out, k);
  for (int shift = 12; shift >= 0; shift -= 4) out[k++] = hex[(crc >> shift) & 0x0F];
  out[k++] = '\n';
  tx_len_ += k;
  tx_[tx_len_] = '\0';
  return true;
}

}  // namespace rig
