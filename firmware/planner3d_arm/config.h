// Build-time configuration of the planner3d arm read-out (pins, converter, timing).
//
// The converter is chosen at build time: define PLANNER3D_ADC_MCP3208 (see ../build.sh --adc
// mcp3208) for a 12-bit MCP3208 on SPI (thesis recommendation 8.2), otherwise the ATmega328P's
// on-chip 10-bit ADC reads the potentiometers on A0-A4 (thesis Appendix C).
#ifndef PLANNER3D_CONFIG_H
#define PLANNER3D_CONFIG_H

#include <stdint.h>

#define FIRMWARE_NAME "planner3d-arm"
#define FIRMWARE_VERSION "1.0.0"

#define N_JOINTS 5

#ifdef PLANNER3D_ADC_MCP3208
#define ADC_BITS 12
#else
#define ADC_BITS 10
#endif
#define ADC_MAX ((1L << ADC_BITS) - 1)

// Oversampling: OVERSAMPLE conversions per joint and frame, sorted; the TRIM lowest and TRIM
// highest are dropped and the rest averaged (a trimmed mean: median-like against spikes, mean-like
// against noise).
#define OVERSAMPLE 10
#define TRIM 3

#define SERIAL_BAUD 115200
#define FRAME_PERIOD_MS 20  // 50 Hz sampling and streaming
#define LCD_PERIOD_MS 200   // 5 Hz LCD refresh

// HD44780 16x2 in 4-bit mode, R/W tied to ground (the common "LCD keypad shield" wiring; it
// leaves D10-D13 free for the SPI converter).
#define LCD_PIN_RS 8
#define LCD_PIN_E 9
#define LCD_PIN_D4 4
#define LCD_PIN_D5 5
#define LCD_PIN_D6 6
#define LCD_PIN_D7 7

// MCP3208 chip select (SPI: MOSI D11, MISO D12, SCK D13); channels CH0-CH4 = joints 1-5.
#define MCP3208_PIN_CS 10

// Electrical range of each joint's potentiometer in centidegrees (hardware README "Joint
// read-out": joints 1-3 270 degrees, wrist joints 4-5 360 degrees). Used only for the LCD; the
// host converts raw counts with the arm file's own calibration.
static const int32_t JOINT_RANGE_CDEG[N_JOINTS] = {27000, 27000, 27000, 36000, 36000};

#endif
