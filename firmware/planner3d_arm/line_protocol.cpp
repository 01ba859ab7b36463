#include "line_protocol.h"

#include <Arduino.h>
#include <util/crc16.h>

uint16_t payloadCrc(const char* payload) {
  uint16_t crc = 0xFFFF;
  while (*payload) crc = _crc_xmodem_update(crc, static_cast<uint8_t>(*payload++));
  return crc;
}

void sendLine(const char* payload) {
  static const char kHex[] = "0123456789ABCDEF";
  uint16_t crc = payloadCrc(payload);
  char tail[8] = {'*', kHex[crc >> 12], kHex[(crc >> 8) & 0xF], kHex[(crc >> 4) & 0xF], kHex[crc & 0xF], '\r', '\n', 0};
  Serial.write('$');
  Serial.write(payload);
  Serial.write(tail);
}
