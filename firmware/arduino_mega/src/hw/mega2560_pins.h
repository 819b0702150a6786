/* Facts of the Arduino Mega 2560 board (its pins_arduino.h and the ATmega2560
   datasheet) as X-macros, plain C so the simavr harness reads the same table.

   MEGA2560_DIGITAL_PINS(X): X(arduino_pin, port_letter, bit)
   MEGA2560_PWM_PINS(X):     X(arduino_pin, timer, channel_letter, timer_bits)
   (D13 is OC0A and OC1C; this table gives OC1C, the 16-bit one.) */
#ifndef CELLBOT_MEGA2560_PINS_H
#define CELLBOT_MEGA2560_PINS_H

#define MEGA2560_DIGITAL_PINS(X)                                                                   \
    X(0, E, 0) X(1, E, 1) X(2, E, 4) X(3, E, 5) X(4, G, 5) X(5, E, 3) X(6, H, 3) X(7, H, 4)      \
    X(8, H, 5) X(9, H, 6) X(10, B, 4) X(11, B, 5) X(12, B, 6) X(13, B, 7) X(14, J, 1)           \
    X(15, J, 0) X(16, H, 1) X(17, H, 0) X(18, D, 3) X(19, D, 2) X(20, D, 1) X(21, D, 0)         \
    X(22, A, 0) X(23, A, 1) X(24, A, 2) X(25, A, 3) X(26, A, 4) X(27, A, 5) X(28, A, 6)         \
    X(29, A, 7) X(30, C, 7) X(31, C, 6) X(32, C, 5) X(33, C, 4) X(34, C, 3) X(35, C, 2)         \
    X(36, C, 1) X(37, C, 0) X(38, D, 7) X(39, G, 2) X(40, G, 1) X(41, G, 0) X(42, L, 7)         \
    X(43, L, 6) X(44, L, 5) X(45, L, 4) X(46, L, 3) X(47, L, 2) X(48, L, 1) X(49, L, 0)         \
    X(50, B, 3) X(51, B, 2) X(52, B, 1) X(53, B, 0)

#define MEGA2560_PWM_PINS(X)                                                                        \
    X(2, 3, B, 16) X(3, 3, C, 16) X(4, 0, B, 8) X(5, 3, A, 16) X(6, 4, A, 16) X(7, 4, B, 16)     \
    X(8, 4, C, 16) X(9, 2, B, 8) X(10, 2, A, 8) X(11, 1, A, 16) X(12, 1, B, 16) X(13, 1, C, 16)  \
    X(44, 5, C, 16) X(45, 5, B, 16) X(46, 5, A, 16)

#endif
