/* The core wired as on the Mega, with the hardware replaced by fakes: a
   simulated clock that ticks the synthesizer like the timer interrupt, a
   TX queue that the test reads back as frames, RAM "EEPROM" and enables. */
#ifndef CELLBOT_TEST_RIG_H
#define CELLBOT_TEST_RIG_H

#include <string.h>

#include <vector>

#include "core/driver.h"
#include "core/frame.h"

struct FakeEnables : CoilEnables {
    uint8_t mask = 0;
    void set(uint8_t driven_mask) override { mask = driven_mask; }
};

struct FakeStorage : Storage {
    uint8_t bytes[CONFIG_RECORD_BYTES];
    bool fail_writes = false;
    int saves = 0;
    FakeStorage() { memset(bytes, 0xFF, sizeof bytes); }
    bool load(uint8_t *data, uint8_t length) override
    {
        memcpy(data, bytes, length);
        return true;
    }
    bool save(const uint8_t *data, uint8_t length) override
    {
        ++saves;
        if (fail_writes)
            return false;
        memcpy(bytes, data, length);
        return true;
    }
};

struct Reply {
    uint8_t msg_id;
    uint16_t seq;
    std::vector<uint8_t> payload;
    template <typename T>
    T as() const
    {
        T value;
        memcpy(&value, payload.data(), sizeof value);
        return value;
    }
};

struct TestRig {
    Synthesizer synthesizer{SYNTHESIS_TICKS_PER_MS};
    FakeEnables enables;
    FakeStorage storage;
    TxQueue tx;
    Driver driver{synthesizer, enables, storage, tx, false, true};
    int16_t counts[COIL_COUNT] = {0, 0, 0, 0, 0, 0};
    uint16_t host_seq = 0;
    std::vector<uint8_t> sent;

    explicit TestRig(bool boot = true)
    {
        if (boot)
            driver.boot(false);
    }

    void write(const uint8_t *bytes, size_t length)
    {
        for (size_t i = 0; i < length; ++i)
            driver.receive(bytes[i]);
    }

    void send(uint8_t msg_id, const void *payload, uint8_t length)
    {
        uint8_t wire[FRAME_MAX_WIRE_BYTES];
        uint8_t n = frame_encode(msg_id, ++host_seq, payload, length, wire);
        write(wire, n);
    }

    template <typename T>
    void send(uint8_t msg_id, const T &payload) { send(msg_id, &payload, sizeof payload); }
    void send(uint8_t msg_id) { send(msg_id, nullptr, 0); }

    /* One synthesis tick and one main-loop pass; the "UART" empties the TX
       queue into `sent` (far faster than 500 kbaud, which is not the point here). */
    void tick()
    {
        synthesizer.tick(counts);
        driver.poll();
        drain();
    }

    void drain()
    {
        uint8_t byte;
        while (tx.pop(byte))
            sent.push_back(byte);
    }

    void run_ms(uint32_t ms)
    {
        for (uint32_t i = 0; i < ms * SYNTHESIS_TICKS_PER_MS; ++i)
            tick();
    }

    /* Every frame the driver sent since the last call, STATUS included unless skipped. */
    std::vector<Reply> replies(bool skip_status = true)
    {
        std::vector<Reply> out;
        FrameReceiver receiver;
        drain();
        for (uint8_t byte : sent) {
            if (receiver.push(byte) != FrameReceiver::kFrame)
                continue;
            FrameView view;
            if (frame_check(receiver.raw(), receiver.raw_length(), view) != kFrameOk)
                continue;
            if (skip_status && view.msg_id == CB_MSG_STATUS)
                continue;
            out.push_back(Reply{view.msg_id, view.seq,
                                std::vector<uint8_t>(view.payload, view.payload + view.payload_length)});
        }
        sent.clear();
        return out;
    }

    /* The single reply to the last request (msg_id 0 if there was not exactly one). */
    Reply reply()
    {
        std::vector<Reply> all = replies();
        return all.size() == 1 ? all[0] : Reply{0, 0, {}};
    }
};

inline cb_set_rolling_t rolling(float frequency_hz, float heading_rad, float amplitude)
{
    cb_set_rolling_t m;
    m.frequency_hz = frequency_hz;
    m.heading_rad = heading_rad;
    m.amplitude = amplitude;
    return m;
}

#endif
