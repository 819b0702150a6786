/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0; check
   value 0x29B1 over "123456789"), the protocol's frame check. Bitwise rather
   than table-driven: 70-byte frames in the main loop do not need the 512 B. */
#ifndef CELLBOT_CRC16_H
#define CELLBOT_CRC16_H

#include <stddef.h>
#include <stdint.h>

uint16_t crc16_ccitt_false(const uint8_t *data, size_t length);

#endif
