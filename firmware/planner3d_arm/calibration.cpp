#include "calibration.h"

#include <avr/eeprom.h>
#include <stddef.h>
#include <util/crc16.h>

namespace {
const uint16_t kMagic = 0x3DA5;
const uint8_t kLayoutVersion = 1;

struct EepromRecord {
  uint16_t magic;
  uint8_t version;
  int32_t offsetCdeg[N_JOINTS];
  int8_t sign[N_JOINTS];
  uint16_t crc;  // CRC-16/CCITT-FALSE of every byte before it
};

uint16_t recordCrc(const EepromRecord& r) {
  const uint8_t* bytes = reinterpret_cast<const uint8_t*>(&r);
  uint16_t crc = 0xFFFF;
  for (uint8_t i = 0; i < offsetof(EepromRecord, crc); ++i) crc = _crc_xmodem_update(crc, bytes[i]);
  return crc;
}

EepromRecord* const kRecordAddress = reinterpret_cast<EepromRecord*>(0);
}  // namespace

void defaultCalibration(JointCalibration* cal) {
  for (uint8_t j = 0; j < N_JOINTS; ++j) {
    cal->offsetCdeg[j] = JOINT_RANGE_CDEG[j] / 2;
    cal->sign[j] = 1;
  }
  cal->fromEeprom = false;
}

void loadCalibration(JointCalibration* cal) {
  EepromRecord r;
  eeprom_read_block(&r, kRecordAddress, sizeof(r));
  bool valid = r.magic == kMagic && r.version == kLayoutVersion && r.crc == recordCrc(r);
  for (uint8_t j = 0; valid && j < N_JOINTS; ++j) valid = r.sign[j] == 1 || r.sign[j] == -1;
  if (!valid) {
    defaultCalibration(cal);
    return;
  }
  for (uint8_t j = 0; j < N_JOINTS; ++j) {
    cal->offsetCdeg[j] = r.offsetCdeg[j];
    cal->sign[j] = r.sign[j];
  }
  cal->fromEeprom = true;
}

void saveCalibration(JointCalibration* cal) {
  EepromRecord r;
  r.magic = kMagic;
  r.version = kLayoutVersion;
  for (uint8_t j = 0; j < N_JOINTS; ++j) {
    r.offsetCdeg[j] = cal->offsetCdeg[j];
    r.sign[j] = cal->sign[j];
  }
  r.crc = recordCrc(r);
  eeprom_update_block(&r, kRecordAddress, sizeof(r));
  cal->fromEeprom = true;
}

int32_t thetaDecidegrees(const JointCalibration& cal, uint8_t joint, uint16_t count) {
  // theta [cdeg] * ADC_MAX, exact in 32 bits: |4095 * 36000| + |36000 * 4095| < 2^31.
  int32_t scaled = static_cast<int32_t>(count) * JOINT_RANGE_CDEG[joint] - cal.offsetCdeg[joint] * ADC_MAX;
  scaled *= cal.sign[joint];
  const int32_t divisor = 10 * ADC_MAX;
  return scaled >= 0 ? (scaled + divisor / 2) / divisor : -((-scaled + divisor / 2) / divisor);
}
