#include "hd44780.h"

#include <Arduino.h>

namespace {
const uint8_t kClear = 0x01;
const uint8_t kEntryIncrement = 0x06;
const uint8_t kDisplayOn = 0x0C;
const uint8_t kFunction4Bit2Line = 0x28;
const uint8_t kSetDdramAddress = 0x80;
const uint8_t kRowAddress[2] = {0x00, 0x40};
}  // namespace

Hd44780::Hd44780(uint8_t rs, uint8_t e, uint8_t d4, uint8_t d5, uint8_t d6, uint8_t d7)
    : rs_(rs), e_(e), data_{d4, d5, d6, d7} {}

void Hd44780::begin() {
  pinMode(rs_, OUTPUT);
  pinMode(e_, OUTPUT);
  for (uint8_t i = 0; i < 4; ++i) pinMode(data_[i], OUTPUT);
  digitalWrite(rs_, LOW);
  digitalWrite(e_, LOW);
  delay(50);  // > 40 ms after Vcc rises to 2.7 V
  write4(0x3);
  delayMicroseconds(4500);
  write4(0x3);
  delayMicroseconds(150);
  write4(0x3);
  delayMicroseconds(150);
  write4(0x2);  // now in 4-bit mode
  delayMicroseconds(150);
  send(kFunction4Bit2Line, false);
  send(kDisplayOn, false);
  clear();
  send(kEntryIncrement, false);
}

void Hd44780::clear() {
  send(kClear, false);
  delayMicroseconds(2000);  // clear takes 1.52 ms
}

void Hd44780::setCursor(uint8_t col, uint8_t row) {
  send(kSetDdramAddress | (kRowAddress[row & 1] + col), false);
}

void Hd44780::print(const char* text) {
  while (*text) send(static_cast<uint8_t>(*text++), true);
}

void Hd44780::pulseEnable() {
  // The controller latches on the falling edge; data is set up before the rising one.
  digitalWrite(e_, HIGH);
  delayMicroseconds(1);
  digitalWrite(e_, LOW);
  delayMicroseconds(1);
}

void Hd44780::write4(uint8_t nibble) {
  for (uint8_t i = 0; i < 4; ++i) digitalWrite(data_[i], (nibble >> i) & 1);
  pulseEnable();
}

void Hd44780::send(uint8_t value, bool isData) {
  digitalWrite(rs_, isData ? HIGH : LOW);
  write4(value >> 4);
  write4(value & 0x0F);
  delayMicroseconds(50);  // most instructions take 37 us
}
