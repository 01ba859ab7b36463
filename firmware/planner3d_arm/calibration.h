// Per-joint zero offsets and signs for the LCD, kept in EEPROM with a magic number and a CRC;
// theta = sign * (count * range / ADC_MAX - offset), the same mapping as the arm file's
// "readout" section (firmware/README.md).
#ifndef PLANNER3D_CALIBRATION_H
#define PLANNER3D_CALIBRATION_H

#include <stdint.h>

#include "config.h"

struct JointCalibration {
  int32_t offsetCdeg[N_JOINTS];  // zero offset, centidegrees
  int8_t sign[N_JOINTS];         // +1 or -1
  bool fromEeprom;               // false: the EEPROM was blank or corrupt, defaults in use
};

// Defaults: zero at mid-travel of each potentiometer, sign +1.
void defaultCalibration(JointCalibration* cal);
// Reads the EEPROM record; falls back to the defaults when its magic or CRC is wrong.
void loadCalibration(JointCalibration* cal);
void saveCalibration(JointCalibration* cal);
// The joint angle in tenths of a degree, rounded half away from zero (one exact rounding).
int32_t thetaDecidegrees(const JointCalibration& cal, uint8_t joint, uint16_t count);

#endif
