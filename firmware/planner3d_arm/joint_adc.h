// Potentiometer read-out: the on-chip 10-bit ADC (A0-A4) or an MCP3208 12-bit converter on SPI,
// chosen at build time (config.h), with oversampling and a trimmed-mean filter.
#ifndef PLANNER3D_JOINT_ADC_H
#define PLANNER3D_JOINT_ADC_H

#include <stdint.h>

#include "config.h"

void jointAdcBegin();
// Fills counts[0..N_JOINTS-1] with the filtered raw counts, 0..ADC_MAX.
void readJointCounts(uint16_t counts[N_JOINTS]);

#endif
