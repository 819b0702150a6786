#include "core/config_record.h"

#include <string.h>

#include "config.h"
#include "core/crc16.h"

namespace {
const uint8_t kMagic[2] = {'c', 'b'};
const uint8_t kPayloadAt = 3;
const uint8_t kCrcAt = kPayloadAt + CB_SET_CONFIG_PAYLOAD_BYTES;
}  // namespace

cb_set_config_t config_defaults()
{
    const float gain[6] = DEFAULT_COIL_GAIN;
    const int8_t sign[6] = DEFAULT_COIL_SIGN;
    cb_set_config_t config;
    memcpy(config.coil_gain, gain, sizeof config.coil_gain);
    memcpy(config.coil_sign, sign, sizeof config.coil_sign);
    config.f_max_hz = DEFAULT_F_MAX_HZ;
    config.amplitude_max = DEFAULT_AMPLITUDE_MAX;
    config.watchdog_timeout_ms = DEFAULT_WATCHDOG_TIMEOUT_MS;
    config.telemetry_period_ms = DEFAULT_TELEMETRY_PERIOD_MS;
    config.chirality = DEFAULT_CHIRALITY;
    return config;
}

uint8_t config_check(const cb_set_config_t &config)
{
    uint8_t error = cb_check_set_config(&config);
    if (error != CB_ERROR_NONE)
        return error;
    return config.chirality == 0 ? (uint8_t)CB_ERROR_OUT_OF_RANGE : (uint8_t)CB_ERROR_NONE;
}

void config_record_encode(const cb_set_config_t &config, uint8_t record[CONFIG_RECORD_BYTES])
{
    record[0] = kMagic[0];
    record[1] = kMagic[1];
    record[2] = CONFIG_RECORD_VERSION;
    memcpy(record + kPayloadAt, &config, CB_SET_CONFIG_PAYLOAD_BYTES);
    uint16_t crc = crc16_ccitt_false(record, kCrcAt);
    record[kCrcAt] = (uint8_t)crc;
    record[kCrcAt + 1] = (uint8_t)(crc >> 8);
}

bool config_record_decode(const uint8_t record[CONFIG_RECORD_BYTES], cb_set_config_t &config)
{
    if (record[0] != kMagic[0] || record[1] != kMagic[1] || record[2] != CONFIG_RECORD_VERSION)
        return false;
    uint16_t crc = (uint16_t)(record[kCrcAt] | (record[kCrcAt + 1] << 8));
    if (crc16_ccitt_false(record, kCrcAt) != crc)
        return false;
    cb_set_config_t candidate;
    memcpy(&candidate, record + kPayloadAt, CB_SET_CONFIG_PAYLOAD_BYTES);
    if (config_check(candidate) != CB_ERROR_NONE)
        return false;
    config = candidate;
    return true;
}
