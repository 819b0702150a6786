#include "hw/eeprom_storage.h"

#include <avr/eeprom.h>
#include <avr/wdt.h>

#include "config.h"

static uint8_t *eeprom_address(uint8_t offset)
{
    return (uint8_t *)(uintptr_t)(CONFIG_EEPROM_ADDRESS + offset);
}

bool EepromStorage::load(uint8_t *data, uint8_t length)
{
    eeprom_read_block(data, eeprom_address(0), length);
    return true;
}

bool EepromStorage::save(const uint8_t *data, uint8_t length)
{
    for (uint8_t i = 0; i < length; ++i) {
        wdt_reset();
        eeprom_update_byte(eeprom_address(i), data[i]);
    }
    eeprom_busy_wait();
    for (uint8_t i = 0; i < length; ++i)
        if (eeprom_read_byte(eeprom_address(i)) != data[i])
            return false;
    return true;
}
