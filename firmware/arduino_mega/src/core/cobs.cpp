#include "core/cobs.h"

size_t cobs_encode(const uint8_t *data, size_t length, uint8_t *out)
{
    size_t code_at = 0, write = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < length; ++i) {
        if (data[i] != 0) {
            out[write++] = data[i];
            ++code;
        }
        if (data[i] == 0 || code == 0xFF) {
            out[code_at] = code;
            code = 1;
            code_at = write++;
            if (data[i] != 0 && i + 1 == length) {
                /* a full block ends exactly at the end: no trailing code byte */
                return code_at;
            }
        }
    }
    out[code_at] = code;
    return write;
}

int cobs_decode(const uint8_t *data, size_t length, uint8_t *out)
{
    size_t read = 0, write = 0;
    while (read < length) {
        uint8_t code = data[read++];
        if (code == 0 || read + code - 1 > length)
            return -1;
        for (uint8_t i = 1; i < code; ++i) {
            if (data[read] == 0)
                return -1;
            out[write++] = data[read++];
        }
        if (code != 0xFF && read < length)
            out[write++] = 0;
    }
    return (int)write;
}
