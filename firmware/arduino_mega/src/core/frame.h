/* Frames of the wire protocol: splitting the byte stream at 0x00, checking a
   frame in the order SPEC.md gives, and building outgoing frames. */
#ifndef CELLBOT_FRAME_H
#define CELLBOT_FRAME_H

#include <stdint.h>

#include "protocol_messages.h"

/* Results of frame_check that are not NACK codes: such frames get no reply. */
enum FrameCheck : uint8_t {
    kFrameOk = CB_ERROR_NONE,
    kFrameCrcError = 0xFE,
    kFramingError = 0xFF,
};

/* Header fields and payload of a frame whose CRC matched. */
struct FrameView {
    uint8_t version;
    uint8_t msg_id;
    uint16_t seq;
    const uint8_t *payload;
    uint8_t payload_length;
};

/* Accumulates wire bytes; at each 0x00 delimiter COBS-decodes what came before. */
class FrameReceiver {
public:
    enum Result : uint8_t { kNothing, kFrame, kFramingFailure };

    FrameReceiver() : length_(0), overflow_(false), raw_length_(0) {}

    /* kFrame: raw() holds a decoded frame of raw_length() bytes (6..70). Empty
       frames (repeated delimiters) are idle fill and give kNothing. */
    Result push(uint8_t byte);
    const uint8_t *raw() const { return raw_; }
    uint8_t raw_length() const { return raw_length_; }

private:
    uint8_t encoded_[CB_MAX_ENCODED_FRAME_BYTES];
    uint8_t length_;
    bool overflow_;
    uint8_t raw_[CB_MAX_ENCODED_FRAME_BYTES];
    uint8_t raw_length_;
};

/* Check a decoded frame up to SPEC 4's check 5: CRC (kFrameCrcError), then
   version, id, payload length (the NACK code), or kFrameOk. `view` is filled
   as far as the header could be read. Direction and state are the driver's
   business (checks 4 and 6), between this and frame_check_values. */
uint8_t frame_check(const uint8_t *raw, uint8_t length, FrameView &view);

/* SPEC 4's checks 7 and 8 on a frame that passed frame_check: every float
   finite, then every field within its limits (the NACK code), or kFrameOk. */
uint8_t frame_check_values(const FrameView &view);

/* Longest wire frame: delimiter + COBS(raw) + delimiter. */
#define FRAME_MAX_WIRE_BYTES (CB_MAX_ENCODED_FRAME_BYTES + 2)

/* Build the wire frame of a message into `out` (FRAME_MAX_WIRE_BYTES);
   returns its length. */
uint8_t frame_encode(uint8_t msg_id, uint16_t seq, const void *payload, uint8_t payload_length, uint8_t *out);

#endif
