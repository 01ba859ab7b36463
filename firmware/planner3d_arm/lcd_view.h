// The LCD page (thesis Appendix C, Figure C.2: the five joint angles on the 16x2 display).
//
//   col  0    5    10   15
//   row0 [ θ1][ θ2][ θ3]F      F: '!' while the EEPROM calibration is blank (defaults in use)
//   row1 [ θ4][ θ5] 10bit
//
// Each angle is a 5-character right-aligned field: tenths of a degree below 100 degrees
// (" 12.3", "-45.6"), whole degrees from 100 on ("  105", " -150").
#ifndef PLANNER3D_LCD_VIEW_H
#define PLANNER3D_LCD_VIEW_H

#include <stdint.h>

#include "calibration.h"
#include "config.h"
#include "hd44780.h"

// out: at least 6 bytes; the 5-character field for an angle in tenths of a degree.
void formatAngleField(int32_t decidegrees, char* out);
void showAngles(Hd44780& lcd, const JointCalibration& cal, const uint16_t counts[N_JOINTS]);

#endif
