/* The protocol state machine of SPEC.md, message by message. */
#include <math.h>

#include "check.h"
#include "rig.h"

TEST(hello_answers_info_and_changes_nothing)
{
    TestRig rig;
    rig.send(CB_MSG_HELLO);
    Reply r = rig.reply();
    CHECK(r.msg_id == CB_MSG_INFO);
    cb_info_t info = r.as<cb_info_t>();
    CHECK(info.protocol_version == 1 && info.definitions_hash == CB_DEFINITIONS_HASH && info.coil_count == 6);
    CHECK(info.capabilities == (CB_CAPABILITY_ROLLING | CB_CAPABILITY_STATIC | CB_CAPABILITY_CONFIG_PERSIST | CB_CAPABILITY_FIELD_SAMPLE |
                               CB_CAPABILITY_RESET));
    CHECK(info.f_max_hz == DEFAULT_F_MAX_HZ && info.watchdog_timeout_ms == DEFAULT_WATCHDOG_TIMEOUT_MS);
    CHECK(info.synthesis_rate_hz == SYNTHESIS_RATE_HZ);
    CHECK(rig.driver.status().state == CB_STATE_IDLE && rig.driver.status().last_seq == rig.host_seq);
}

TEST(set_rolling_acks_activates_and_drives_all_coils)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    Reply r = rig.reply();
    CHECK(r.msg_id == CB_MSG_ACK && r.as<cb_ack_t>().ack_seq == rig.host_seq &&
          r.as<cb_ack_t>().ack_msg_id == CB_MSG_SET_ROLLING);
    CHECK(rig.driver.status().state == CB_STATE_ACTIVE && rig.enables.mask == 0x3F);
    CHECK(rig.driver.status().frequency_hz == 2.0f && rig.driver.status().amplitude == 0.8f);
    rig.run_ms(20);
    CHECK(rig.counts[4] != 0);
}

TEST(set_rolling_beyond_config_limits_is_refused_and_changes_nothing)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(DEFAULT_F_MAX_HZ + 1.0f, 0.0f, 0.5f)); /* inside the protocol's 100 Hz */
    Reply r = rig.reply();
    CHECK(r.msg_id == CB_MSG_NACK && r.as<cb_nack_t>().error == CB_ERROR_OUT_OF_RANGE);
    CHECK(rig.driver.status().state == CB_STATE_IDLE && rig.driver.status().rejected == 1);
    CHECK(rig.driver.status().last_seq == 0);
    rig.tick();
    CHECK(rig.counts[0] == 0 && rig.enables.mask == 0);
}

TEST(set_static_holds_a_constant_field)
{
    TestRig rig;
    cb_set_static_t m = {0.5f, -0.25f, 0.0f};
    rig.send(CB_MSG_SET_STATIC, m);
    CHECK(rig.reply().msg_id == CB_MSG_ACK);
    rig.run_ms(5);
    CHECK(rig.counts[0] == 128 && rig.counts[1] == -128 && rig.counts[2] == -64 && rig.counts[4] == 0);
    CHECK(rig.enables.mask == 0x0F);
    cb_set_static_t too_big = {0.0f, 0.0f, 1.0f};
    cb_set_config_t config = config_defaults();
    config.amplitude_max = 0.5f;
    rig.send(CB_MSG_STOP);
    rig.send(CB_MSG_SET_CONFIG, config);
    rig.replies();
    rig.send(CB_MSG_SET_STATIC, too_big);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_OUT_OF_RANGE);
}

TEST(stop_switches_everything_off_at_once)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    rig.run_ms(10);
    rig.replies();
    rig.send(CB_MSG_STOP);
    CHECK(rig.reply().msg_id == CB_MSG_ACK);
    CHECK(rig.enables.mask == 0 && rig.driver.status().state == CB_STATE_IDLE);
    rig.tick();
    for (int16_t v : rig.counts)
        CHECK(v == 0);
    CHECK(rig.driver.status().frequency_hz == 0.0f);
}

TEST(watchdog_trips_to_fault_and_recovers)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    rig.replies();
    rig.run_ms(DEFAULT_WATCHDOG_TIMEOUT_MS - 1);
    CHECK(rig.driver.status().state == CB_STATE_ACTIVE);
    rig.send(CB_MSG_HEARTBEAT); /* feeds */
    CHECK(rig.reply().msg_id == CB_MSG_ACK);
    rig.run_ms(DEFAULT_WATCHDOG_TIMEOUT_MS - 1);
    CHECK(rig.driver.status().state == CB_STATE_ACTIVE);
    rig.run_ms(1);
    rig.replies();
    const DriverStatus &s = rig.driver.status();
    CHECK(s.state == CB_STATE_FAULT && s.fault == CB_FAULT_WATCHDOG && s.watchdog_trips == 1);
    CHECK(rig.enables.mask == 0);
    for (int16_t v : rig.counts)
        CHECK(v == 0);
    rig.send(CB_MSG_SET_ROLLING, rolling(1.0f, 0.0f, 0.5f));
    CHECK(rig.reply().msg_id == CB_MSG_ACK);
    CHECK(s.state == CB_STATE_ACTIVE && s.fault == CB_FAULT_NONE && s.watchdog_trips == 1);
}

TEST(nacked_messages_do_not_feed_the_watchdog)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    rig.run_ms(DEFAULT_WATCHDOG_TIMEOUT_MS / 2);
    rig.send(CB_MSG_SET_ROLLING, rolling(50.0f, 0.5f, 0.8f)); /* NACK */
    rig.run_ms(DEFAULT_WATCHDOG_TIMEOUT_MS / 2 + 1);
    CHECK(rig.driver.status().state == CB_STATE_FAULT);
}

TEST(set_config_only_when_idle_and_checked)
{
    TestRig rig;
    cb_set_config_t config = config_defaults();
    config.f_max_hz = 5.0f;
    config.chirality = -1;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    rig.replies();
    rig.send(CB_MSG_SET_CONFIG, config);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_BAD_STATE);
    rig.send(CB_MSG_STOP);
    rig.replies();
    cb_set_config_t no_chirality = config;
    no_chirality.chirality = 0;
    rig.send(CB_MSG_SET_CONFIG, no_chirality);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_OUT_OF_RANGE);
    rig.send(CB_MSG_SET_CONFIG, config);
    CHECK(rig.reply().msg_id == CB_MSG_ACK);
    rig.send(CB_MSG_GET_CONFIG);
    Reply r = rig.reply();
    CHECK(r.msg_id == CB_MSG_CONFIG && r.as<cb_config_t>().f_max_hz == 5.0f && r.as<cb_config_t>().chirality == -1);
    rig.send(CB_MSG_SET_ROLLING, rolling(6.0f, 0.5f, 0.8f)); /* above the new f_max */
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_OUT_OF_RANGE);
}

TEST(saved_config_survives_a_reboot_and_corruption_gives_defaults)
{
    TestRig rig;
    cb_set_config_t config = config_defaults();
    config.watchdog_timeout_ms = 1234;
    rig.send(CB_MSG_SET_CONFIG, config);
    rig.send(CB_MSG_SAVE_CONFIG);
    std::vector<Reply> replies = rig.replies();
    CHECK(replies.size() == 2 && replies[1].msg_id == CB_MSG_ACK && rig.storage.saves == 1);

    TestRig rebooted(false);
    memcpy(rebooted.storage.bytes, rig.storage.bytes, sizeof rig.storage.bytes);
    rebooted.driver.boot(false);
    CHECK(rebooted.driver.config().watchdog_timeout_ms == 1234);

    TestRig corrupted(false);
    memcpy(corrupted.storage.bytes, rig.storage.bytes, sizeof rig.storage.bytes);
    corrupted.storage.bytes[10] ^= 0x40;
    corrupted.driver.boot(false);
    CHECK(corrupted.driver.config().watchdog_timeout_ms == DEFAULT_WATCHDOG_TIMEOUT_MS);
}

TEST(save_config_reports_storage_failure)
{
    TestRig rig;
    rig.storage.fail_writes = true;
    rig.send(CB_MSG_SAVE_CONFIG);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_STORAGE_FAILED);
}

TEST(status_every_telemetry_period_with_counters)
{
    TestRig rig;
    const uint8_t garbage[] = {0x00, 0x03, 0x11, 0x00, 0x02, 0x05, 0x05, 0x05, 0x05, 0x05, 0x05, 0x05, 0x00};
    rig.write(garbage, sizeof garbage); /* one framing error (bad COBS), one CRC error */
    rig.run_ms(1000);
    std::vector<Reply> all = rig.replies(false);
    CHECK_MSG(all.size() == 1000 / DEFAULT_TELEMETRY_PERIOD_MS, "%zu STATUS frames", all.size());
    cb_status_t last = all.back().as<cb_status_t>();
    CHECK(last.uptime_ms == 1000 && last.state == CB_STATE_IDLE);
    CHECK(last.framing_errors + last.crc_errors == 2 && last.frames_ok == 0);
    for (size_t i = 1; i < all.size(); ++i)
        CHECK(all[i].seq == (uint16_t)(all[i - 1].seq + 1));
}

TEST(driver_to_host_messages_are_unknown_to_the_driver)
{
    TestRig rig;
    cb_ack_t ack = {1, 2};
    rig.send(CB_MSG_ACK, ack);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_UNKNOWN_MESSAGE);
}

TEST(reset_by_hardware_watchdog_reports_fault_reset)
{
    TestRig rig(false);
    rig.driver.boot(true);
    CHECK(rig.driver.status().fault == CB_FAULT_RESET && rig.driver.status().state == CB_STATE_IDLE);
}

TEST(check_order_state_before_values_and_direction_before_length)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    rig.replies();
    cb_set_config_t bad = config_defaults();
    bad.f_max_hz = 500.0f; /* out of range, and NaN below: BAD_STATE wins while ACTIVE */
    rig.send(CB_MSG_SET_CONFIG, bad);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_BAD_STATE);
    bad.f_max_hz = NAN;
    rig.send(CB_MSG_SET_CONFIG, bad);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_BAD_STATE);
    rig.send(CB_MSG_SAVE_CONFIG);
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_BAD_STATE && rig.storage.saves == 0);
    rig.send(CB_MSG_SET_CONFIG, &bad, 8); /* a wrong length is BAD_LENGTH in any state */
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_BAD_LENGTH);
    uint8_t short_ack[1] = {7};
    rig.send(CB_MSG_ACK, short_ack, sizeof short_ack); /* a driver->host id is unknown whatever its length */
    CHECK(rig.reply().as<cb_nack_t>().error == CB_ERROR_UNKNOWN_MESSAGE);
}

TEST(a_new_telemetry_period_takes_effect_at_once)
{
    TestRig rig;
    cb_set_config_t config = config_defaults();
    config.telemetry_period_ms = 1000;
    rig.send(CB_MSG_SET_CONFIG, config);
    rig.run_ms(1200);
    rig.replies(false);
    rig.run_ms(300); /* mid-period of 1000 ms */
    config.telemetry_period_ms = 50;
    rig.send(CB_MSG_SET_CONFIG, config);
    rig.replies(false);
    rig.run_ms(51);
    std::vector<Reply> frames = rig.replies(false);
    CHECK(frames.size() == 1 && frames[0].msg_id == CB_MSG_STATUS);
}

TEST(replies_that_do_not_fit_are_counted)
{
    TestRig rig;
    for (int i = 0; i < 50; ++i) /* 50 HEARTBEATs with nothing draining the queue */
        rig.send(CB_MSG_HEARTBEAT);
    uint32_t dropped = rig.driver.status().replies_dropped;
    std::vector<Reply> acks = rig.replies();
    CHECK_MSG(acks.size() + dropped == 50 && dropped > 0, "%zu ACKs, %u dropped", acks.size(), (unsigned)dropped);
    rig.run_ms(DEFAULT_TELEMETRY_PERIOD_MS);
    std::vector<Reply> status = rig.replies(false);
    CHECK(!status.empty() && status.back().as<cb_status_t>().replies_dropped == dropped);
}

TEST(field_sample_reports_the_tick_phase_duties_and_watchdog_trip)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.0f, 0.5f));
    rig.run_ms(10);
    rig.replies();
    rig.send(CB_MSG_GET_FIELD_SAMPLE);
    cb_field_sample_t fed = rig.reply().as<cb_field_sample_t>();
    CHECK(fed.tick == 10 * SYNTHESIS_TICKS_PER_MS && fed.driven_coils == 0x33 && fed.watchdog_trip_tick == 0);
    CHECK(fed.phase == 80UL * phase_increment(2.0f, SYNTHESIS_RATE_HZ));
    for (int i = 0; i < COIL_COUNT; ++i)
        CHECK(fabsf(fed.duty[i] * PWM_TOP - rig.counts[i]) < 1e-3f);
    rig.run_ms(DEFAULT_WATCHDOG_TIMEOUT_MS + 5);
    rig.replies();
    rig.send(CB_MSG_GET_FIELD_SAMPLE);
    cb_field_sample_t tripped = rig.reply().as<cb_field_sample_t>();
    CHECK_MSG(tripped.watchdog_trip_tick == fed.tick + DEFAULT_WATCHDOG_TIMEOUT_MS * SYNTHESIS_TICKS_PER_MS,
              "trip at %u, fed at %u", (unsigned)tripped.watchdog_trip_tick, (unsigned)fed.tick);
    CHECK(tripped.driven_coils == 0);
    for (int i = 0; i < COIL_COUNT; ++i)
        CHECK(tripped.duty[i] == 0.0f);
}

TEST(reset_acks_switches_off_and_reads_no_more_frames)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(2.0f, 0.5f, 0.8f));
    rig.run_ms(5);
    rig.replies();
    rig.send(CB_MSG_RESET);
    CHECK(rig.reply().msg_id == CB_MSG_ACK && rig.driver.restart_requested());
    rig.tick();
    CHECK(rig.driver.status().state == CB_STATE_IDLE && rig.enables.mask == 0);
    for (int i = 0; i < COIL_COUNT; ++i)
        CHECK(rig.counts[i] == 0);
    rig.send(CB_MSG_HELLO);
    CHECK(rig.replies().empty());
}

TEST(reset_is_unknown_to_a_driver_that_cannot_restart)
{
    Synthesizer synthesizer{SYNTHESIS_TICKS_PER_MS};
    FakeEnables enables;
    FakeStorage storage;
    TxQueue tx;
    Driver driver{synthesizer, enables, storage, tx, false, false};
    driver.boot(false);
    uint8_t wire[FRAME_MAX_WIRE_BYTES];
    uint8_t n = frame_encode(CB_MSG_RESET, 1, nullptr, 0, wire);
    for (uint8_t i = 0; i < n; ++i)
        driver.receive(wire[i]);
    CHECK(!driver.restart_requested() && driver.status().rejected == 1);
}
