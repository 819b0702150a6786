#include "core/driver.h"

#include <math.h>
#include <string.h>

Driver::Driver(Synthesizer &synthesizer, CoilEnables &enables, Storage &storage, TxQueue &tx, bool isr_load_measured,
               bool restartable)
    : synthesizer_(synthesizer), enables_(enables), storage_(storage), tx_(tx), config_(config_defaults()),
      tx_seq_(0), isr_load_measured_(isr_load_measured), restartable_(restartable), restart_requested_(false),
      isr_cycles_(0), seen_trips_(0), frame_end_tick_(0), next_status_tick_(0),
      watchdog_trip_tick_(0), driven_coils_(0)
{
    memset(&status_, 0, sizeof status_);
    status_.state = CB_STATE_IDLE;
    scale_.synthesis_rate_hz = SYNTHESIS_RATE_HZ;
    scale_.pwm_top = PWM_TOP;
    scale_.duty_limit = LIMIT_COIL_DUTY_COUNTS;
}

void Driver::boot(bool reset_by_hardware_watchdog)
{
    uint8_t record[CONFIG_RECORD_BYTES];
    if (!storage_.load(record, sizeof record) || !config_record_decode(record, config_))
        config_ = config_defaults();
    stop_field(CB_STATE_IDLE);
    status_.fault = reset_by_hardware_watchdog ? CB_FAULT_RESET : CB_FAULT_NONE;
    seen_trips_ = synthesizer_.trip_count();
    next_status_tick_ = synthesizer_.ticks() + telemetry_period_ticks();
}

bool Driver::receive(uint8_t byte)
{
    if (restart_requested_) /* the ACK of RESET was the last answer before the restart */
        return false;
    FrameReceiver::Result result = receiver_.push(byte);
    if (result == FrameReceiver::kNothing)
        return false;
    if (result == FrameReceiver::kFramingFailure) {
        ++status_.framing_errors;
        return true;
    }
    frame_end_tick_ = synthesizer_.ticks();
    handle_frame(receiver_.raw(), receiver_.raw_length());
    return true;
}

void Driver::handle_frame(const uint8_t *raw, uint8_t length)
{
    FrameView frame;
    uint8_t check = frame_check(raw, length, frame);
    if (check == kFramingError) {
        ++status_.framing_errors;
        return;
    }
    if (check == kFrameCrcError) {
        ++status_.crc_errors;
        return;
    }
    ++status_.frames_ok;
    /* SPEC 4's order: a driver->host id is unknown here whatever its length */
    if ((check == CB_ERROR_NONE || check == CB_ERROR_BAD_LENGTH) && !cb_is_host_to_driver(frame.msg_id))
        check = CB_ERROR_UNKNOWN_MESSAGE;
    if (check == CB_ERROR_NONE)
        check = state_check(frame.msg_id);
    if (check == CB_ERROR_NONE)
        check = frame_check_values(frame);
    if (check == CB_ERROR_NONE)
        check = execute(frame);
    if (check != CB_ERROR_NONE) {
        ++status_.rejected;
        send_nack(frame, check);
        return;
    }
    /* accepted: feeds the command watchdog */
    status_.last_seq = frame.seq;
    if (synthesizer_.is_on())
        synthesizer_.feed(watchdog_ticks_left());
    if (frame.msg_id == CB_MSG_HELLO)
        send_info();
    else if (frame.msg_id == CB_MSG_GET_CONFIG)
        send(CB_MSG_CONFIG, &config_, sizeof config_);
    else if (frame.msg_id == CB_MSG_GET_FIELD_SAMPLE)
        send_field_sample();
    else
        send_ack(frame);
}

/* SPEC 4's check 6: the configuration never changes, nor is written, under a running field. */
uint8_t Driver::state_check(uint8_t msg_id) const
{
    bool config_command = msg_id == CB_MSG_SET_CONFIG || msg_id == CB_MSG_SAVE_CONFIG;
    return config_command && status_.state == CB_STATE_ACTIVE ? (uint8_t)CB_ERROR_BAD_STATE : (uint8_t)CB_ERROR_NONE;
}

/* Command-specific checks and effects; CB_ERROR_NONE when accepted. */
uint8_t Driver::execute(const FrameView &frame)
{
    switch (frame.msg_id) {
    case CB_MSG_SET_ROLLING: {
        cb_set_rolling_t command;
        memcpy(&command, frame.payload, sizeof command);
        return set_rolling(command);
    }
    case CB_MSG_SET_STATIC: {
        cb_set_static_t command;
        memcpy(&command, frame.payload, sizeof command);
        return set_static(command);
    }
    case CB_MSG_SET_CONFIG: {
        cb_set_config_t config;
        memcpy(&config, frame.payload, sizeof config);
        return set_config(config);
    }
    case CB_MSG_SAVE_CONFIG: {
        uint8_t record[CONFIG_RECORD_BYTES];
        config_record_encode(config_, record);
        return storage_.save(record, sizeof record) ? (uint8_t)CB_ERROR_NONE : (uint8_t)CB_ERROR_STORAGE_FAILED;
    }
    case CB_MSG_STOP:
        stop_field(CB_STATE_IDLE);
        status_.fault = CB_FAULT_NONE;
        return CB_ERROR_NONE;
    case CB_MSG_RESET:
        if (!restartable_)
            return CB_ERROR_UNKNOWN_MESSAGE; /* without capability RESET the message is not this driver's */
        stop_field(CB_STATE_IDLE);
        restart_requested_ = true;
        return CB_ERROR_NONE;
    default: /* HELLO, HEARTBEAT, GET_CONFIG, GET_FIELD_SAMPLE change nothing */
        return CB_ERROR_NONE;
    }
}

uint8_t Driver::set_rolling(const cb_set_rolling_t &command)
{
    if (command.frequency_hz > config_.f_max_hz || command.amplitude > config_.amplitude_max)
        return CB_ERROR_OUT_OF_RANGE;
    CoilPlan &plan = synthesizer_.draft();
    plan_rolling(config_, scale_, command.frequency_hz, command.heading_rad, command.amplitude, plan);
    apply_plan(plan_driven_coils(plan));
    status_.frequency_hz = command.frequency_hz;
    status_.heading_rad = command.heading_rad;
    status_.amplitude = command.amplitude;
    return CB_ERROR_NONE;
}

uint8_t Driver::set_static(const cb_set_static_t &command)
{
    if (fabsf(command.bx) > config_.amplitude_max || fabsf(command.by) > config_.amplitude_max ||
        fabsf(command.bz) > config_.amplitude_max)
        return CB_ERROR_OUT_OF_RANGE;
    CoilPlan &plan = synthesizer_.draft();
    plan_static(config_, scale_, command.bx, command.by, command.bz, plan);
    apply_plan(plan_driven_coils(plan));
    /* a static field has no frequency; its direction and magnitude stand in for heading and amplitude */
    status_.frequency_hz = 0.0f;
    status_.heading_rad = atan2f(command.by, command.bx);
    status_.amplitude = sqrtf(command.bx * command.bx + command.by * command.by + command.bz * command.bz);
    return CB_ERROR_NONE;
}

uint8_t Driver::set_config(const cb_set_config_t &config)
{
    uint8_t error = config_check(config); /* the chirality rule beside the limits already checked */
    if (error != CB_ERROR_NONE)
        return error;
    bool new_period = config.telemetry_period_ms != config_.telemetry_period_ms;
    config_ = config;
    if (new_period) /* at once: the next STATUS one new period from now */
        next_status_tick_ = synthesizer_.ticks() + telemetry_period_ticks();
    return CB_ERROR_NONE;
}

void Driver::apply_plan(uint8_t driven_mask)
{
    /* enables first, so the coils the new plan drives are live when its first tick lands */
    enables_.set(driven_mask);
    driven_coils_ = driven_mask;
    synthesizer_.publish(watchdog_ticks_left());
    status_.state = CB_STATE_ACTIVE;
    status_.fault = CB_FAULT_NONE;
}

void Driver::stop_field(uint8_t state)
{
    synthesizer_.switch_off();
    enables_.set(0);
    driven_coils_ = 0;
    status_.state = state;
    status_.frequency_hz = status_.heading_rad = status_.amplitude = 0.0f;
}

uint32_t Driver::telemetry_period_ticks() const
{
    return (uint32_t)config_.telemetry_period_ms * SYNTHESIS_TICKS_PER_MS;
}

/* Ticks the watchdog has left: it runs from the end of the frame that fed it. */
uint16_t Driver::watchdog_ticks_left() const
{
    uint32_t timeout = (uint32_t)config_.watchdog_timeout_ms * SYNTHESIS_TICKS_PER_MS;
    uint32_t elapsed = synthesizer_.ticks() - frame_end_tick_;
    return elapsed < timeout ? (uint16_t)(timeout - elapsed) : 1;
}

void Driver::poll()
{
    uint8_t trips = synthesizer_.trip_count();
    if (trips != seen_trips_) {
        status_.watchdog_trips += (uint8_t)(trips - seen_trips_);
        seen_trips_ = trips;
        watchdog_trip_tick_ = synthesizer_.deadline_tick(synthesizer_.ticks());
        if (!synthesizer_.is_on()) { /* no newer command was published since the trip */
            stop_field(CB_STATE_FAULT);
            status_.fault = CB_FAULT_WATCHDOG;
        }
    }
    uint32_t now = synthesizer_.ticks();
    if ((int32_t)(now - next_status_tick_) >= 0) {
        send_status();
        next_status_tick_ += telemetry_period_ticks();
        if ((int32_t)(now - next_status_tick_) >= 0) /* fell behind (e.g. an EEPROM write): resynchronise */
            next_status_tick_ = now + telemetry_period_ticks();
    }
}

void Driver::send(uint8_t msg_id, const void *payload, uint8_t length)
{
    uint8_t wire[FRAME_MAX_WIRE_BYTES];
    uint8_t n = frame_encode(msg_id, tx_seq_, payload, length, wire);
    if (tx_.free_space() < n) { /* host not reading: drop whole frames, never parts, and count them */
        ++status_.replies_dropped;
        return;
    }
    for (uint8_t i = 0; i < n; ++i)
        tx_.push(wire[i]);
    ++tx_seq_;
}

void Driver::send_ack(const FrameView &frame)
{
    cb_ack_t ack;
    ack.ack_seq = frame.seq;
    ack.ack_msg_id = frame.msg_id;
    send(CB_MSG_ACK, &ack, sizeof ack);
}

void Driver::send_nack(const FrameView &frame, uint8_t error)
{
    cb_nack_t nack;
    nack.ack_seq = frame.seq;
    nack.ack_msg_id = frame.msg_id;
    nack.error = error;
    send(CB_MSG_NACK, &nack, sizeof nack);
}

void Driver::send_info()
{
    cb_info_t info;
    info.protocol_version = CB_PROTOCOL_VERSION;
    info.firmware_major = FIRMWARE_VERSION_MAJOR;
    info.firmware_minor = FIRMWARE_VERSION_MINOR;
    info.firmware_patch = FIRMWARE_VERSION_PATCH;
    info.definitions_hash = CB_DEFINITIONS_HASH;
    info.rig_id = RIG_ID;
    info.capabilities = CB_CAPABILITY_ROLLING | CB_CAPABILITY_STATIC | CB_CAPABILITY_CONFIG_PERSIST |
                        CB_CAPABILITY_FIELD_SAMPLE | (restartable_ ? CB_CAPABILITY_RESET : 0) |
                        (isr_load_measured_ ? CB_CAPABILITY_ISR_LOAD : 0);
    info.coil_count = COIL_COUNT;
    info.f_max_hz = config_.f_max_hz;
    info.amplitude_max = config_.amplitude_max;
    info.watchdog_timeout_ms = config_.watchdog_timeout_ms;
    info.telemetry_period_ms = config_.telemetry_period_ms;
    info.synthesis_rate_hz = SYNTHESIS_RATE_HZ;
    send(CB_MSG_INFO, &info, sizeof info);
}

void Driver::send_status()
{
    cb_status_t s;
    s.state = status_.state;
    s.fault = status_.fault;
    s.last_seq = status_.last_seq;
    s.uptime_ms = synthesizer_.uptime_ms();
    s.frequency_hz = status_.frequency_hz;
    s.heading_rad = status_.heading_rad;
    s.amplitude = status_.amplitude;
    s.frames_ok = status_.frames_ok;
    s.crc_errors = status_.crc_errors;
    s.framing_errors = status_.framing_errors;
    s.rejected = status_.rejected;
    s.watchdog_trips = status_.watchdog_trips;
    s.isr_load_permille =
        isr_load_measured_ ? (uint16_t)((uint32_t)isr_cycles_ * 1000UL / (CPU_HZ / SYNTHESIS_RATE_HZ)) : 0;
    s.replies_dropped = status_.replies_dropped;
    send(CB_MSG_STATUS, &s, sizeof s);
}

void Driver::send_field_sample()
{
    Synthesizer::Sample sample;
    synthesizer_.sample(sample);
    cb_field_sample_t m;
    m.tick = sample.tick;
    m.phase = sample.phase;
    m.watchdog_trip_tick = watchdog_trip_tick_;
    m.driven_coils = driven_coils_;
    for (uint8_t i = 0; i < COIL_COUNT; ++i)
        m.duty[i] = (float)sample.counts[i] / PWM_TOP;
    send(CB_MSG_FIELD_SAMPLE, &m, sizeof m);
}
