// The serial line protocol (firmware/README.md): every line the arm sends is
//   '$' PAYLOAD '*' CRC "\r\n"
// with CRC the CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of the PAYLOAD bytes, four upper-case
// hex digits. Commands from the host are plain lines ending in '\n'.
#ifndef PLANNER3D_LINE_PROTOCOL_H
#define PLANNER3D_LINE_PROTOCOL_H

#include <stdint.h>

uint16_t payloadCrc(const char* payload);
// Writes one framed line to Serial.
void sendLine(const char* payload);

#endif
