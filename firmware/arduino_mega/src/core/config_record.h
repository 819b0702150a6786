/* The configuration as stored in EEPROM: magic "cb", record version, the
   SET_CONFIG payload, CRC-16 over all of it. A record that fails any check
   (blank or worn EEPROM, other firmware, interrupted write) reads as absent,
   and the driver falls back to the defaults of config.h. */
#ifndef CELLBOT_CONFIG_RECORD_H
#define CELLBOT_CONFIG_RECORD_H

#include <stdint.h>

#include "protocol_messages.h"

#define CONFIG_RECORD_VERSION 1
#define CONFIG_RECORD_BYTES (3 + CB_SET_CONFIG_PAYLOAD_BYTES + 2)

/* The configuration config.h defines. */
cb_set_config_t config_defaults();

/* CB_ERROR_NONE if a configuration is acceptable (protocol limits, chirality
   +-1), else the NACK code. */
uint8_t config_check(const cb_set_config_t &config);

void config_record_encode(const cb_set_config_t &config, uint8_t record[CONFIG_RECORD_BYTES]);

/* True and `config` filled if the record is intact and acceptable. */
bool config_record_decode(const uint8_t record[CONFIG_RECORD_BYTES], cb_set_config_t &config);

#endif
