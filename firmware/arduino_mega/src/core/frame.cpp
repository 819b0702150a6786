#include "core/frame.h"

#include <string.h>

#include "core/cobs.h"
#include "core/crc16.h"

FrameReceiver::Result FrameReceiver::push(uint8_t byte)
{
    if (byte != 0) {
        if (length_ < sizeof encoded_)
            encoded_[length_++] = byte;
        else
            overflow_ = true;
        return kNothing;
    }
    uint8_t length = length_;
    bool overflow = overflow_;
    length_ = 0;
    overflow_ = false;
    if (overflow)
        return kFramingFailure;
    if (length == 0)
        return kNothing;
    int decoded = cobs_decode(encoded_, length, raw_);
    if (decoded < CB_MIN_RAW_FRAME_BYTES || decoded > CB_MAX_RAW_FRAME_BYTES)
        return kFramingFailure;
    raw_length_ = (uint8_t)decoded;
    return kFrame;
}

uint8_t frame_check(const uint8_t *raw, uint8_t length, FrameView &view)
{
    if (length < CB_MIN_RAW_FRAME_BYTES || length > CB_MAX_RAW_FRAME_BYTES)
        return kFramingError;
    uint8_t body = (uint8_t)(length - CB_CRC_BYTES);
    uint16_t crc = (uint16_t)(raw[body] | (raw[body + 1] << 8));
    if (crc16_ccitt_false(raw, body) != crc)
        return kFrameCrcError;
    view.version = raw[0];
    view.msg_id = raw[1];
    view.seq = (uint16_t)(raw[2] | (raw[3] << 8));
    view.payload = raw + CB_HEADER_BYTES;
    view.payload_length = (uint8_t)(body - CB_HEADER_BYTES);
    if (view.version != CB_PROTOCOL_VERSION)
        return CB_ERROR_BAD_VERSION;
    int expected = cb_payload_bytes(view.msg_id);
    if (expected < 0)
        return CB_ERROR_UNKNOWN_MESSAGE;
    if (view.payload_length != expected)
        return CB_ERROR_BAD_LENGTH;
    return kFrameOk;
}

uint8_t frame_check_values(const FrameView &view)
{
    return cb_check_payload(view.msg_id, view.payload);
}

uint8_t frame_encode(uint8_t msg_id, uint16_t seq, const void *payload, uint8_t payload_length, uint8_t *out)
{
    uint8_t raw[CB_MAX_RAW_FRAME_BYTES];
    raw[0] = CB_PROTOCOL_VERSION;
    raw[1] = msg_id;
    raw[2] = (uint8_t)seq;
    raw[3] = (uint8_t)(seq >> 8);
    memcpy(raw + CB_HEADER_BYTES, payload, payload_length);
    uint8_t body = (uint8_t)(CB_HEADER_BYTES + payload_length);
    uint16_t crc = crc16_ccitt_false(raw, body);
    raw[body] = (uint8_t)crc;
    raw[body + 1] = (uint8_t)(crc >> 8);
    out[0] = 0;
    uint8_t encoded = (uint8_t)cobs_encode(raw, body + CB_CRC_BYTES, out + 1);
    out[encoded + 1] = 0;
    return (uint8_t)(encoded + 2);
}
