// A small HD44780 character-LCD driver (4-bit bus, write only, R/W tied low): Debian ships no
// LiquidCrystal library, so the firmware builds with nothing but the Arduino core.
#ifndef PLANNER3D_HD44780_H
#define PLANNER3D_HD44780_H

#include <stdint.h>

class Hd44780 {
 public:
  Hd44780(uint8_t rs, uint8_t e, uint8_t d4, uint8_t d5, uint8_t d6, uint8_t d7);
  // Power-on initialisation by instruction (HD44780 datasheet, Figure 24): 4-bit, 2 lines, 5x8.
  void begin();
  void clear();
  void setCursor(uint8_t col, uint8_t row);
  // Writes the characters of a NUL-terminated string from the cursor on.
  void print(const char* text);

 private:
  void pulseEnable();
  void write4(uint8_t nibble);
  void send(uint8_t value, bool isData);
  uint8_t rs_, e_, data_[4];
};

#endif
