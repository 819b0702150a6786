/* Every golden vector of protocol/vectors decodes as the vector says, through
   the firmware's own COBS, CRC and checks; and the driver answers each bad one
   as SPEC.md requires (counted, NACKed with the right code, or silent). */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include <vector>

#include "check.h"
#include "core/cobs.h"
#include "core/crc16.h"
#include "core/frame.h"
#include "rig.h"

struct ProtocolVector {
    const char *name;
    const uint8_t *frame;
    size_t length;
    uint8_t result; /* kFrameOk, kFramingError, kFrameCrcError, or a NACK code */
    uint8_t msg_id;
    uint16_t seq;
    bool (*fields)(const uint8_t *payload);
};

/* SPEC 7.6: from reset, a configuration and a SET_ROLLING, then `ticks` ticks. */
struct SynthesisVector {
    const char *name;
    void (*fill)(cb_set_config_t &config, cb_set_rolling_t &command);
    uint32_t synthesis_rate_hz;
    uint32_t ticks;
    uint32_t phase;
    float duty[COIL_COUNT];
    float duty_tolerance;
};

#include "vectors.inc"

TEST(crc_check_value_matches_vectors)
{
    CHECK(crc16_ccitt_false((const uint8_t *)kCrcCheckInput, strlen(kCrcCheckInput)) == kCrcCheckExpected);
    CHECK(crc16_ccitt_false((const uint8_t *)"123456789", 9) == 0x29B1);
}

TEST(vectors_use_these_definitions)
{
    CHECK(kVectorsDefinitionsHash == CB_DEFINITIONS_HASH);
}

TEST(every_vector_decodes_as_expected)
{
    for (const ProtocolVector &v : kProtocolVectors) {
        FrameReceiver receiver;
        int frames = 0, framing_failures = 0;
        uint8_t result = 0xAA;
        FrameView view;
        memset(&view, 0, sizeof view);
        for (size_t i = 0; i < v.length; ++i) {
            FrameReceiver::Result r = receiver.push(v.frame[i]);
            if (r == FrameReceiver::kFramingFailure) {
                ++framing_failures;
                result = kFramingError;
            } else if (r == FrameReceiver::kFrame) {
                ++frames;
                result = frame_check(receiver.raw(), receiver.raw_length(), view);
                if (result == kFrameOk)
                    result = frame_check_values(view);
            }
        }
        CHECK_MSG(frames + framing_failures == 1, "%s: %d frames, %d framing failures", v.name, frames,
                  framing_failures);
        CHECK_MSG(result == v.result, "%s: result %d, expected %d", v.name, result, v.result);
        if (v.result == kFrameOk && result == kFrameOk) {
            CHECK_MSG(view.msg_id == v.msg_id && view.seq == v.seq, "%s: id %d seq %d", v.name, view.msg_id,
                      view.seq);
            CHECK_MSG(v.fields(view.payload), "%s: fields differ", v.name);
        }
    }
}

TEST(driver_answers_bad_vectors_as_specified)
{
    for (const ProtocolVector &v : kProtocolVectors) {
        if (v.result == kFrameOk)
            continue;
        TestRig rig;
        rig.write(v.frame, v.length);
        std::vector<Reply> replies = rig.replies();
        const DriverStatus &s = rig.driver.status();
        if (v.result == kFramingError) {
            CHECK_MSG(s.framing_errors == 1 && replies.empty(), "%s: framing %u", v.name, s.framing_errors);
        } else if (v.result == kFrameCrcError) {
            CHECK_MSG(s.crc_errors == 1 && replies.empty(), "%s: crc %u", v.name, s.crc_errors);
        } else {
            CHECK_MSG(s.frames_ok == 1 && s.rejected == 1, "%s: ok %u rejected %u", v.name, s.frames_ok, s.rejected);
            CHECK_MSG(replies.size() == 1 && replies[0].msg_id == CB_MSG_NACK &&
                          replies[0].as<cb_nack_t>().error == v.result,
                      "%s: expected NACK %d", v.name, v.result);
        }
        CHECK_MSG(s.state == CB_STATE_IDLE, "%s: state changed", v.name);
    }
}

TEST(cobs_round_trips_every_length)
{
    uint32_t seed = 12345;
    for (size_t length = 0; length <= 300; ++length) {
        std::vector<uint8_t> data(length), encoded(length + length / 254 + 2), decoded(length + 2);
        for (size_t i = 0; i < length; ++i) {
            seed = seed * 1103515245u + 12345u;
            uint8_t b = (uint8_t)(seed >> 16);
            data[i] = (length % 3 == 0) ? (uint8_t)(b | 1) : (b < 40 ? 0 : b); /* runs without zeros, and zeros */
        }
        size_t n = cobs_encode(data.data(), length, encoded.data());
        CHECK_MSG(n <= length + length / 254 + 1, "length %zu encodes to %zu", length, n);
        CHECK_MSG(memchr(encoded.data(), 0, n) == nullptr, "length %zu: zero in output", length);
        int m = cobs_decode(encoded.data(), n, decoded.data());
        CHECK_MSG(m == (int)length && memcmp(decoded.data(), data.data(), length) == 0, "length %zu: %d", length, m);
    }
    const uint8_t bad[] = {0x05, 0x01, 0x02};
    uint8_t out[8];
    CHECK(cobs_decode(bad, sizeof bad, out) == -1);
}

/* The driver itself, through FIELD_SAMPLE: exact accumulator, duties within the stated tolerance. */
TEST(field_samples_match_the_synthesis_vectors)
{
    for (const SynthesisVector &v : kSynthesisVectors) {
        CHECK_MSG(v.synthesis_rate_hz == SYNTHESIS_RATE_HZ, "%s: vector rate %u", v.name, (unsigned)v.synthesis_rate_hz);
        TestRig rig;
        cb_set_config_t config;
        cb_set_rolling_t command;
        v.fill(config, command);
        rig.send(CB_MSG_SET_CONFIG, config);
        rig.send(CB_MSG_SET_ROLLING, command);
        for (uint32_t t = 1; t <= v.ticks; ++t) {
            rig.tick();
            if (t % 800 == 0)
                rig.send(CB_MSG_HEARTBEAT); /* keeps the watchdog fed; the accumulator does not care */
        }
        rig.replies();
        rig.send(CB_MSG_GET_FIELD_SAMPLE);
        Reply reply = rig.reply();
        CHECK_MSG(reply.msg_id == CB_MSG_FIELD_SAMPLE, "%s: reply 0x%02X", v.name, reply.msg_id);
        cb_field_sample_t sample = reply.as<cb_field_sample_t>();
        CHECK_MSG(sample.tick == v.ticks && sample.phase == v.phase, "%s: tick %u phase %u, expected %u %u", v.name,
                  (unsigned)sample.tick, (unsigned)sample.phase, (unsigned)v.ticks, (unsigned)v.phase);
        for (int i = 0; i < COIL_COUNT; ++i)
            CHECK_MSG(fabsf(sample.duty[i] - v.duty[i]) <= v.duty_tolerance, "%s: coil %d duty %f, expected %f",
                      v.name, i, (double)sample.duty[i], (double)v.duty[i]);
    }
}
