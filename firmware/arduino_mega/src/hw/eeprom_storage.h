/* The configuration record in the AVR's EEPROM. */
#ifndef CELLBOT_EEPROM_STORAGE_H
#define CELLBOT_EEPROM_STORAGE_H

#include "core/driver.h"

class EepromStorage : public Storage {
public:
    bool load(uint8_t *data, uint8_t length) override;
    /* Writes only changed bytes (3.3 ms each), resetting the hardware watchdog
       between them, then verifies by reading back. */
    bool save(const uint8_t *data, uint8_t length) override;
};

#endif
