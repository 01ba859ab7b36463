// planner3d arm read-out firmware (Arduino Uno / ATmega328P).
//
// Reads the five joint potentiometers, shows the angles on the 16x2 LCD (thesis Appendix C) and
// streams raw counts to the planner over USB serial. Protocol, wiring and flashing:
// firmware/README.md.
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "calibration.h"
#include "config.h"
#include "hd44780.h"
#include "joint_adc.h"
#include "lcd_view.h"
#include "line_protocol.h"

namespace {
Hd44780 lcd(LCD_PIN_RS, LCD_PIN_E, LCD_PIN_D4, LCD_PIN_D5, LCD_PIN_D6, LCD_PIN_D7);
JointCalibration calibration;
uint16_t counts[N_JOINTS];
uint16_t sequence = 0;
bool streaming = true;
unsigned long nextFrameMs = 0;
unsigned long nextLcdMs = 0;

const uint8_t kCommandMax = 40;
char command[kCommandMax + 1];
uint8_t commandLength = 0;
bool commandOverflow = false;

void sendSample() {
  char payload[48];
  int n = snprintf(payload, sizeof(payload), "A,%u", sequence++);
  for (uint8_t j = 0; j < N_JOINTS; ++j) n += snprintf(payload + n, sizeof(payload) - n, ",%u", counts[j]);
  sendLine(payload);
}

void sendIdentity() {
  char payload[40];
  snprintf(payload, sizeof(payload), "ID,%s,%s,%d,%d", FIRMWARE_NAME, FIRMWARE_VERSION, ADC_BITS, N_JOINTS);
  sendLine(payload);
}

void sendOffsets() {
  char payload[96];
  int n = snprintf(payload, sizeof(payload), "OFS,%s", calibration.fromEeprom ? "EE" : "DEF");
  for (uint8_t j = 0; j < N_JOINTS; ++j) n += snprintf(payload + n, sizeof(payload) - n, ",%ld", calibration.offsetCdeg[j]);
  for (uint8_t j = 0; j < N_JOINTS; ++j) n += snprintf(payload + n, sizeof(payload) - n, ",%d", calibration.sign[j]);
  sendLine(payload);
}

void sendError(const char* reason) {
  char payload[48];
  snprintf(payload, sizeof(payload), "ERR,%s", reason);
  sendLine(payload);
}

// "OFS j offset_cdeg sign": joint 1-5, offset in centidegrees (|offset| <= 36000), sign +1/-1.
void setOffset(char* args) {
  char* end;
  long joint = strtol(args, &end, 10);
  if (end == args || joint < 1 || joint > N_JOINTS) return sendError("joint must be 1-5");
  args = end;
  long offset = strtol(args, &end, 10);
  if (end == args || offset < -36000 || offset > 36000) return sendError("offset must be -36000..36000 cdeg");
  args = end;
  long sign = strtol(args, &end, 10);
  if (end == args || (sign != 1 && sign != -1)) return sendError("sign must be 1 or -1");
  while (*end == ' ') ++end;
  if (*end) return sendError("trailing characters");
  calibration.offsetCdeg[joint - 1] = offset;
  calibration.sign[joint - 1] = static_cast<int8_t>(sign);
  saveCalibration(&calibration);
  sendOffsets();
}

void handleCommand(char* line) {
  if (strcmp(line, "ID") == 0) {
    sendIdentity();
  } else if (strcmp(line, "START") == 0) {
    streaming = true;
    sendLine("OK,START");
  } else if (strcmp(line, "STOP") == 0) {
    streaming = false;
    sendLine("OK,STOP");
  } else if (strcmp(line, "OFS?") == 0) {
    sendOffsets();
  } else if (strncmp(line, "OFS ", 4) == 0) {
    setOffset(line + 4);
  } else {
    sendError("unknown command");
  }
}

void pollSerial() {
  while (Serial.available() > 0) {
    char c = static_cast<char>(Serial.read());
    if (c == '\r') continue;
    if (c == '\n') {
      command[commandLength] = 0;
      if (commandOverflow) {
        sendError("command too long");
      } else if (commandLength > 0) {
        handleCommand(command);
      }
      commandLength = 0;
      commandOverflow = false;
    } else if (commandLength < kCommandMax) {
      command[commandLength++] = c;
    } else {
      commandOverflow = true;
    }
  }
}
}  // namespace

void setup() {
  Serial.begin(SERIAL_BAUD);
  loadCalibration(&calibration);
  jointAdcBegin();
  lcd.begin();
  lcd.setCursor(0, 0);
  lcd.print(FIRMWARE_NAME);
  lcd.setCursor(0, 1);
  lcd.print("fw " FIRMWARE_VERSION);
  nextFrameMs = millis();
  nextLcdMs = nextFrameMs + LCD_PERIOD_MS;
}

void loop() {
  pollSerial();
  unsigned long now = millis();
  if (static_cast<long>(now - nextFrameMs) >= 0) {
    nextFrameMs += FRAME_PERIOD_MS;
    if (static_cast<long>(now - nextFrameMs) > 0) nextFrameMs = now + FRAME_PERIOD_MS;  // fell behind
    readJointCounts(counts);
    if (streaming) sendSample();
    if (static_cast<long>(now - nextLcdMs) >= 0) {
      nextLcdMs = now + LCD_PERIOD_MS;
      showAngles(lcd, calibration, counts);
    }
  }
}
