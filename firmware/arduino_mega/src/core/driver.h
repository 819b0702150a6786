/* The coil driver's protocol state machine (protocol/SPEC.md): receives frames,
   answers every message, keeps IDLE / ACTIVE / FAULT, plans the field, feeds
   the command watchdog, and sends STATUS every telemetry period.

   Hardware-free: the main loop hands it bytes and calls poll(); it talks to
   the hardware through the Synthesizer (coil duties), CoilEnables, Storage
   (EEPROM) and the TX byte queue the UART drains. */
#ifndef CELLBOT_DRIVER_H
#define CELLBOT_DRIVER_H

#include <stdint.h>

#include "config.h"
#include "core/byte_queue.h"
#include "core/config_record.h"
#include "core/field_plan.h"
#include "core/frame.h"
#include "core/synthesizer.h"
#include "protocol_messages.h"

static_assert((uint32_t)CB_SET_CONFIG_WATCHDOG_TIMEOUT_MS_MAX * SYNTHESIS_TICKS_PER_MS <= 65535UL,
              "the watchdog countdown is 16-bit: longest timeout in ticks must fit");

class CoilEnables {
public:
    /* Bit i: coil i's two enable lines high. */
    virtual void set(uint8_t driven_mask) = 0;
};

class Storage {
public:
    virtual bool load(uint8_t *data, uint8_t length) = 0;
    /* True only if the data reads back as written. */
    virtual bool save(const uint8_t *data, uint8_t length) = 0;
};

typedef ByteQueue<UART_TX_QUEUE_BYTES> TxQueue;

/* Counters and applied command that STATUS reports. */
struct DriverStatus {
    uint8_t state;
    uint8_t fault;
    uint16_t last_seq;
    float frequency_hz;
    float heading_rad;
    float amplitude;
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t framing_errors;
    uint32_t rejected;
    uint32_t watchdog_trips;
    uint32_t replies_dropped;
};

class Driver {
public:
    /* `isr_load_measured`: the hardware reports the synthesis interrupt's
       cycles (set_isr_cycles), advertised as capability ISR_LOAD.
       `restartable`: the main loop restarts the MCU when restart_requested()
       (after the ACK has left), advertised as capability RESET. */
    Driver(Synthesizer &synthesizer, CoilEnables &enables, Storage &storage, TxQueue &tx, bool isr_load_measured,
           bool restartable);

    /* Once at start: load the configuration (defaults if the record is bad). */
    void boot(bool reset_by_hardware_watchdog);

    /* One byte received from the host; true when it ended a frame (which may
       have queued a reply: the caller starts the transmitter). */
    bool receive(uint8_t byte);

    /* Watchdog trips and telemetry; call often (every loop iteration). */
    void poll();

    /* Cycles the last synthesis interrupt took; STATUS reports them as a CPU
       share (the division happens only then, not in every loop pass). */
    void set_isr_cycles(uint16_t cycles) { isr_cycles_ = cycles; }

    const DriverStatus &status() const { return status_; }
    /* A RESET was ACKed: the field is off; restart once the ACK is sent, read no more frames. */
    bool restart_requested() const { return restart_requested_; }
    const cb_set_config_t &config() const { return config_; }
    uint16_t tx_seq() const { return tx_seq_; }

private:
    void handle_frame(const uint8_t *raw, uint8_t length);
    uint8_t state_check(uint8_t msg_id) const;
    uint8_t execute(const FrameView &frame);
    uint8_t set_rolling(const cb_set_rolling_t &command);
    uint8_t set_static(const cb_set_static_t &command);
    uint8_t set_config(const cb_set_config_t &config);
    void stop_field(uint8_t state);
    void apply_plan(uint8_t driven_mask);
    void send(uint8_t msg_id, const void *payload, uint8_t length);
    void send_ack(const FrameView &frame);
    void send_nack(const FrameView &frame, uint8_t error);
    void send_info();
    void send_status();
    void send_field_sample();
    uint16_t watchdog_ticks_left() const;
    uint32_t telemetry_period_ticks() const;

    Synthesizer &synthesizer_;
    CoilEnables &enables_;
    Storage &storage_;
    TxQueue &tx_;
    FrameReceiver receiver_;
    cb_set_config_t config_;
    DriverStatus status_;
    PlanScale scale_;
    uint16_t tx_seq_;
    const bool isr_load_measured_;
    const bool restartable_;
    bool restart_requested_;
    uint16_t isr_cycles_;
    uint8_t seen_trips_;
    uint32_t frame_end_tick_;
    uint32_t next_status_tick_;
    uint32_t watchdog_trip_tick_;
    uint8_t driven_coils_;
};

#endif
