#include "joint_adc.h"

#include <Arduino.h>

namespace {

#ifdef PLANNER3D_ADC_MCP3208
uint8_t spiTransfer(uint8_t out) {
  SPDR = out;
  while (!(SPSR & (1 << SPIF))) {
  }
  return SPDR;
}

// One single-ended conversion of channel 0-7 (MCP3208 datasheet, Figure 6-1: start bit, SGL=1,
// D2 D1 D0, then 12 data bits MSB first).
uint16_t convert(uint8_t channel) {
  digitalWrite(MCP3208_PIN_CS, LOW);
  spiTransfer(0x06 | (channel >> 2));
  uint8_t high = spiTransfer(static_cast<uint8_t>(channel << 6)) & 0x0F;
  uint8_t low = spiTransfer(0x00);
  digitalWrite(MCP3208_PIN_CS, HIGH);
  return (static_cast<uint16_t>(high) << 8) | low;
}
#else
uint16_t convert(uint8_t channel) { return analogRead(A0 + channel); }
#endif

void sortSmall(uint16_t* v, uint8_t n) {
  for (uint8_t i = 1; i < n; ++i) {
    uint16_t x = v[i];
    int8_t j = i - 1;
    while (j >= 0 && v[j] > x) {
      v[j + 1] = v[j];
      --j;
    }
    v[j + 1] = x;
  }
}

}  // namespace

void jointAdcBegin() {
#ifdef PLANNER3D_ADC_MCP3208
  pinMode(MCP3208_PIN_CS, OUTPUT);  // D10 is also SS: as an output it keeps the SPI a master
  digitalWrite(MCP3208_PIN_CS, HIGH);
  pinMode(MOSI, OUTPUT);
  pinMode(SCK, OUTPUT);
  pinMode(MISO, INPUT);
  SPCR = (1 << SPE) | (1 << MSTR) | (1 << SPR0);  // mode 0, MSB first, f_osc/16 = 1 MHz
#endif
}

void readJointCounts(uint16_t counts[N_JOINTS]) {
  uint16_t samples[OVERSAMPLE];
  for (uint8_t j = 0; j < N_JOINTS; ++j) {
    convert(j);  // settle the multiplexer / sample-and-hold on the new channel, discarded
    for (uint8_t k = 0; k < OVERSAMPLE; ++k) samples[k] = convert(j);
    sortSmall(samples, OVERSAMPLE);
    uint32_t sum = 0;
    for (uint8_t k = TRIM; k < OVERSAMPLE - TRIM; ++k) sum += samples[k];
    const uint8_t kept = OVERSAMPLE - 2 * TRIM;
    counts[j] = static_cast<uint16_t>((sum + kept / 2) / kept);
  }
}
