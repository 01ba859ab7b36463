#include "lcd_view.h"

#include <stdio.h>
#include <string.h>

namespace {
void rightAlign(const char* text, char* out) {
  uint8_t n = strlen(text);
  if (n > 5) {
    strcpy(out, "  ***");
    return;
  }
  memset(out, ' ', 5 - n);
  strcpy(out + 5 - n, text);
}
}  // namespace

void formatAngleField(int32_t decidegrees, char* out) {
  char text[12];
  bool negative = decidegrees < 0;
  int32_t magnitude = negative ? -decidegrees : decidegrees;
  if (magnitude < 1000) {
    snprintf(text, sizeof(text), "%s%ld.%ld", negative ? "-" : "", magnitude / 10, magnitude % 10);
  } else {
    int32_t degrees = (magnitude + 5) / 10;  // half away from zero
    snprintf(text, sizeof(text), "%s%ld", negative ? "-" : "", degrees);
  }
  rightAlign(text, out);
}

void showAngles(Hd44780& lcd, const JointCalibration& cal, const uint16_t counts[N_JOINTS]) {
  char row[17];
  for (uint8_t j = 0; j < 3; ++j) formatAngleField(thetaDecidegrees(cal, j, counts[j]), row + 5 * j);
  row[15] = cal.fromEeprom ? ' ' : '!';
  row[16] = 0;
  lcd.setCursor(0, 0);
  lcd.print(row);
  for (uint8_t j = 3; j < 5; ++j) formatAngleField(thetaDecidegrees(cal, j, counts[j]), row + 5 * (j - 3));
  snprintf(row + 10, 7, " %2dbit", ADC_BITS);
  lcd.setCursor(0, 1);
  lcd.print(row);
}
