/* Consistent Overhead Byte Stuffing: removes every 0x00 from a frame so 0x00
   can delimit frames on the wire (protocol/SPEC.md, framing). */
#ifndef CELLBOT_COBS_H
#define CELLBOT_COBS_H

#include <stddef.h>
#include <stdint.h>

/* Encode `length` bytes into `out` (room for length + length / 254 + 1 bytes).
   Returns the encoded length; the result contains no 0x00. */
size_t cobs_encode(const uint8_t *data, size_t length, uint8_t *out);

/* Decode `length` encoded bytes (no delimiter) into `out` (room for `length`
   bytes). Returns the decoded length, or -1 if the input is not valid COBS
   (a zero byte, or a code running past the end). */
int cobs_decode(const uint8_t *data, size_t length, uint8_t *out);

#endif
