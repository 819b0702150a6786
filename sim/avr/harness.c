/* cellbot-avr-harness: runs the coil-driver firmware ELF on simavr's ATmega2560.

   - UART0 is bridged to a pty (free and realtime modes; the path is printed)
     or to the control pipe (lockstep mode). Host bytes enter at the line rate.
   - Coil duties are sampled at the end of every synthesis interrupt from the
     OCR and PORT registers of the pin map in the firmware's config.h, and
     streamed as binary records with their cycle (see README.md).
   - Interrupt cycles are measured for the synthesis and UART vectors.
   - free: as fast as possible; realtime: paced to the wall clock; lockstep:
     the parent says how far to run and gets that interval's duties and bytes.
   - --eeprom FILE: the EEPROM lives in FILE across runs (read at start,
     rewritten atomically whenever the firmware changed it).

   Usage: cellbot-avr-harness [--mode free|realtime|lockstep] [--duty-fd FD]
                              [--cycles N] [--baud B] [--eeprom FILE] FIRMWARE.elf */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_eeprom.h>
#include <avr_extint.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_interrupts.h>
#include <sim_io.h>
#include <sim_irq.h>

#include "config.h"
#include "hw/mega2560_pins.h"

#define CPU_FREQUENCY 16000000UL
/* Vectors of the firmware's interrupts (avr-libc iomxx0_1.h; hw/main.cpp, hw/uart.cpp). */
#define VECTOR_SYNTHESIS 47 /* TIMER5_COMPA */
#define VECTOR_UART_RX 25   /* USART0_RX */
#define VECTOR_UART_UDRE 26 /* USART0_UDRE */
/* simavr counts the instructions from the vector to RETI; the hardware adds its
   interrupt response (5 cycles with a 3-byte PC) and RETI (5). */
#define ISR_UNCOUNTED_CYCLES 10
#define COILS 6
#define SLICE_CYCLES 1000 /* pty, pacing and stdin checks this often (62.5 us simulated) */
#define EEPROM_BYTES 4096 /* ATmega2560 */
/* Bridged modes: run this far between pty checks (250 us simulated, ~40 us of work), and let
   simulated time lead the wall clock by at most this much before waiting on the pty. */
#define BRIDGE_STEP_CYCLES (4 * SLICE_CYCLES)
#define BRIDGE_MAX_AHEAD_S 0.0002

/* ---- the pin map, as data-space addresses ------------------------------------ */

static uint16_t ocr_address(int timer, char channel)
{
    /* avr-libc iomxx0_1.h */
    static const uint16_t base[6] = {0x47, 0x88, 0xB3, 0x98, 0xA8, 0x128};
    int index = channel - 'A';
    if (timer == 0 || timer == 2)
        return (uint16_t)(base[timer] + index); /* 8-bit registers */
    return (uint16_t)(base[timer] + 2 * index);
}

static uint16_t port_address(char port)
{
    switch (port) {
    case 'A': return 0x22;
    case 'B': return 0x25;
    case 'C': return 0x28;
    case 'D': return 0x2B;
    case 'E': return 0x2E;
    case 'F': return 0x31;
    case 'G': return 0x34;
    case 'H': return 0x102;
    case 'J': return 0x105;
    case 'K': return 0x108;
    case 'L': return 0x10B;
    }
    return 0;
}

typedef struct {
    uint16_t address;
    uint8_t wide; /* 16-bit OCR */
} pwm_input_t;

typedef struct {
    uint16_t address;
    uint8_t mask;
} digital_pin_t;

typedef struct {
    pwm_input_t right, left;
    digital_pin_t enable_right, enable_left;
} coil_pins_t;

static pwm_input_t pwm_input(int pin)
{
    pwm_input_t p = {0, 0};
#define X(arduino, timer, ch, bits)                             \
    if (pin == arduino) {                                       \
        p.address = ocr_address(timer, #ch[0]);                 \
        p.wide = (bits) == 16;                                  \
    }
    MEGA2560_PWM_PINS(X)
#undef X
    return p;
}

static digital_pin_t digital_pin(int pin)
{
    digital_pin_t d = {0, 0};
#define X(arduino, port, bit)                                   \
    if (pin == arduino) {                                       \
        d.address = port_address(#port[0]);                     \
        d.mask = (uint8_t)(1u << (bit));                        \
    }
    MEGA2560_DIGITAL_PINS(X)
#undef X
    return d;
}

static coil_pins_t coils[COILS];

static void load_pin_map(void)
{
#define X(i, pwm_r, pwm_l, en_r, en_l)   \
    coils[i].right = pwm_input(pwm_r);        \
    coils[i].left = pwm_input(pwm_l);         \
    coils[i].enable_right = digital_pin(en_r); \
    coils[i].enable_left = digital_pin(en_l);
    COIL_PINS(X)
#undef X
}

/* ---- state ------------------------------------------------------------------- */

typedef struct {
    uint64_t cycle;
    float duty[COILS];
} duty_record_t; /* 32 bytes, little-endian: the documented duty channel */

typedef struct {
    uint64_t count, total, min, max, started;
} isr_stats_t;

typedef struct {
    uint8_t *data;
    size_t length, capacity;
} buffer_t;

static avr_t *avr;
static avr_irq_t *uart_input;
static buffer_t uart_in, uart_out, duty_out;
static size_t uart_in_read;
static uint64_t next_input_cycle, cycles_per_byte;
static float last_duty[COILS];
static int have_last_duty;
static isr_stats_t stats_synthesis, stats_rx, stats_udre;
static volatile sig_atomic_t stop_requested;

/* ---- external interrupts: never polled at every cycle ------------------------------ */

/* A pin that can raise an external interrupt (D2, D3, D18-21) and reads low
   in low-level mode makes simavr poll it every cycle (6x slower); D2/D3 carry
   PWM. simavr's reset (a RESET request, the hardware watchdog) turns that
   polling back on, so the extint module's reset hook turns it off again. */
static void (*extint_reset)(struct avr_io_t *io);

static void extint_lenient(void)
{
    for (int i = 0; i < 8; ++i)
        avr_extint_set_strict_lvl_trig(avr, (uint8_t)i, 0);
}

static void extint_reset_lenient(struct avr_io_t *io)
{
    if (extint_reset)
        extint_reset(io);
    extint_lenient();
}

static void keep_extint_lenient(void)
{
    extint_lenient();
    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (io->kind && !strcmp(io->kind, "extint")) {
            extint_reset = io->reset;
            io->reset = extint_reset_lenient;
            return;
        }
    fprintf(stderr, "cellbot-avr-harness: no extint module found; a reset makes the simulation slower\n");
}

/* ---- the EEPROM in a file ------------------------------------------------------ */

static const char *eeprom_path;
static uint8_t eeprom_saved[EEPROM_BYTES];

static uint8_t *eeprom_memory(void)
{
    avr_eeprom_desc_t d = {NULL, 0, EEPROM_BYTES};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &d);
    return d.ee;
}

/* At start: the file's image, if there is one of the right size (else the erased 0xFF of a new part). */
static int eeprom_load(void)
{
    memcpy(eeprom_saved, eeprom_memory(), EEPROM_BYTES);
    FILE *f = fopen(eeprom_path, "rb");
    if (!f)
        return errno == ENOENT ? 0 : -1;
    uint8_t image[EEPROM_BYTES];
    size_t n = fread(image, 1, sizeof image, f);
    fclose(f);
    if (n != sizeof image) {
        fprintf(stderr, "cellbot-avr-harness: %s is not a %d-byte EEPROM image; starting erased\n", eeprom_path,
                EEPROM_BYTES);
        return 0;
    }
    avr_eeprom_desc_t d = {image, 0, EEPROM_BYTES};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d);
    memcpy(eeprom_saved, image, EEPROM_BYTES);
    return 0;
}

/* Whenever the firmware wrote something new: temporary file, then rename, so a crash never leaves half. */
static void eeprom_sync(void)
{
    if (!eeprom_path)
        return;
    const uint8_t *now = eeprom_memory();
    if (memcmp(now, eeprom_saved, EEPROM_BYTES) == 0)
        return;
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.tmp", eeprom_path);
    FILE *f = fopen(tmp, "wb");
    if (!f || fwrite(now, 1, EEPROM_BYTES, f) != EEPROM_BYTES || fclose(f) != 0 || rename(tmp, eeprom_path) != 0) {
        fprintf(stderr, "cellbot-avr-harness: cannot write %s (%s)\n", eeprom_path, strerror(errno));
        return;
    }
    memcpy(eeprom_saved, now, EEPROM_BYTES);
}

static void buffer_append(buffer_t *b, const void *data, size_t n)
{
    if (b->length + n > b->capacity) {
        size_t capacity = b->capacity ? b->capacity : 4096;
        while (capacity < b->length + n)
            capacity *= 2;
        b->data = realloc(b->data, capacity);
        if (!b->data) {
            fprintf(stderr, "cellbot-avr-harness: out of memory\n");
            exit(1);
        }
        b->capacity = capacity;
    }
    memcpy(b->data + b->length, data, n);
    b->length += n;
}

static uint16_t read_ocr(pwm_input_t p)
{
    uint16_t v = avr->data[p.address];
    if (p.wide)
        v |= (uint16_t)(avr->data[p.address + 1] << 8);
    return v;
}

static int pin_high(digital_pin_t d) { return (avr->data[d.address] & d.mask) != 0; }

/* Signed duty of each coil: (right - left) / TOP while both enables are high, else 0. */
static void sample_duties(int force)
{
    duty_record_t r;
    r.cycle = avr->cycle;
    for (int i = 0; i < COILS; ++i) {
        int driven = pin_high(coils[i].enable_right) && pin_high(coils[i].enable_left);
        int counts = (int)read_ocr(coils[i].right) - (int)read_ocr(coils[i].left);
        r.duty[i] = driven ? (float)counts / PWM_TOP : 0.0f;
    }
    if (!force && have_last_duty && memcmp(r.duty, last_duty, sizeof last_duty) == 0)
        return;
    memcpy(last_duty, r.duty, sizeof last_duty);
    have_last_duty = 1;
    buffer_append(&duty_out, &r, sizeof r);
}

/* ---- simavr hooks -------------------------------------------------------------- */

static void isr_running(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    isr_stats_t *s = param;
    if (value) {
        s->started = avr->cycle;
        return;
    }
    uint64_t cycles = avr->cycle - s->started + ISR_UNCOUNTED_CYCLES;
    if (s->count == 0 || cycles < s->min)
        s->min = cycles;
    if (cycles > s->max)
        s->max = cycles;
    s->total += cycles;
    s->count++;
    if (s == &stats_synthesis)
        sample_duties(0);
}

static void uart_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    uint8_t byte = (uint8_t)value;
    buffer_append(&uart_out, &byte, 1);
}

/* The firmware sleeps in idle mode; without this simavr's default would usleep. */
static void sleep_hook(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

static void watch_isr(int vector, isr_stats_t *stats)
{
    avr_irq_t *irq = avr_get_interrupt_irq(avr, (uint8_t)vector);
    avr_irq_register_notify(irq + AVR_INT_IRQ_RUNNING, isr_running, stats);
}

/* Host bytes enter the UART at the line rate (simavr's 11 bits per byte), as
   they would over a wire: no flow control exists between host and Mega. */
static void feed_uart(void)
{
    while (uart_in_read < uart_in.length && avr->cycle >= next_input_cycle) {
        avr_raise_irq(uart_input, uart_in.data[uart_in_read++]);
        next_input_cycle = (next_input_cycle > avr->cycle ? next_input_cycle : avr->cycle) + cycles_per_byte;
    }
    if (uart_in_read == uart_in.length)
        uart_in.length = uart_in_read = 0;
}

static void queue_input(const uint8_t *data, size_t n)
{
    if (uart_in_read == uart_in.length && next_input_cycle < avr->cycle)
        next_input_cycle = avr->cycle;
    buffer_append(&uart_in, data, n);
}

static int run_until(uint64_t target)
{
    while (avr->cycle < target) {
        feed_uart();
        uint64_t slice_end = avr->cycle + SLICE_CYCLES;
        if (uart_in_read < uart_in.length && next_input_cycle < slice_end)
            slice_end = next_input_cycle; /* the next host byte enters on time */
        if (slice_end > target)
            slice_end = target;
        while (avr->cycle < slice_end) {
            int state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) {
                fprintf(stderr, "cellbot-avr-harness: firmware stopped (state %d) at cycle %llu\n", state,
                        (unsigned long long)avr->cycle);
                return -1;
            }
        }
    }
    return 0;
}

/* ---- output of figures --------------------------------------------------------- */

static void print_isr(FILE *f, const char *name, const isr_stats_t *s)
{
    fprintf(f, " %s_count=%llu %s_min=%llu %s_max=%llu %s_mean=%.2f", name, (unsigned long long)s->count, name,
            (unsigned long long)s->min, name, (unsigned long long)s->max, name,
            s->count ? (double)s->total / s->count : 0.0);
}

static void print_stats(FILE *f)
{
    fprintf(f, "stats cycle=%llu frequency=%lu synthesis_rate_hz=%lu", (unsigned long long)avr->cycle,
            (unsigned long)CPU_FREQUENCY, (unsigned long)SYNTHESIS_RATE_HZ);
    print_isr(f, "synthesis", &stats_synthesis);
    print_isr(f, "uart_rx", &stats_rx);
    print_isr(f, "uart_udre", &stats_udre);
    fprintf(f, "\n");
    fflush(f);
}

static void write_all(int fd, const uint8_t *data, size_t n)
{
    while (n) {
        ssize_t w = write(fd, data, n);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            return;
        }
        data += w;
        n -= (size_t)w;
    }
}

/* ---- modes ---------------------------------------------------------------------- */

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Commands on stdin, one per line; answers on `out`:
     w HEX      queue bytes for the UART (no answer)
     r CYCLE    run to CYCLE; answer "ok CYCLE_NOW N_RECORDS N_BYTES\n", then the
                duty records (32 B each, the first the state at the start), then
                the UART bytes the firmware sent
     s          answer one "stats ..." line
     q          quit */
static int run_lockstep(FILE *out)
{
    char *line = NULL;
    size_t size = 0;
    ssize_t n;
    while ((n = getline(&line, &size, stdin)) > 0) {
        if (line[0] == 'w') {
            for (ssize_t i = 2; i + 1 < n; i += 2) {
                int hi = hex_value(line[i]), lo = hex_value(line[i + 1]);
                if (hi < 0 || lo < 0)
                    break;
                uint8_t byte = (uint8_t)(hi << 4 | lo);
                queue_input(&byte, 1);
            }
        } else if (line[0] == 'r') {
            uint64_t target = strtoull(line + 2, NULL, 10);
            duty_out.length = 0;
            sample_duties(1);
            int failed = run_until(target);
            eeprom_sync();
            fprintf(out, "%s %llu %zu %zu\n", failed ? "crashed" : "ok", (unsigned long long)avr->cycle,
                    duty_out.length / sizeof(duty_record_t), uart_out.length);
            fwrite(duty_out.data, 1, duty_out.length, out);
            fwrite(uart_out.data, 1, uart_out.length, out);
            fflush(out);
            uart_out.length = 0;
            if (failed)
                return 1;
        } else if (line[0] == 's') {
            print_stats(out);
        } else if (line[0] == 'q') {
            break;
        } else {
            fprintf(stderr, "cellbot-avr-harness: unknown command %.20s", line);
            return 2;
        }
    }
    free(line);
    return 0;
}

static double wall_seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int open_bridge_pty(char *name, size_t name_size, int *slave)
{
    int master;
    char path[128];
    if (openpty(&master, slave, path, NULL, NULL) < 0) {
        perror("cellbot-avr-harness: openpty");
        return -1;
    }
    struct termios t;
    tcgetattr(*slave, &t);
    cfmakeraw(&t);
    tcsetattr(*slave, TCSANOW, &t);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    snprintf(name, name_size, "%s", path);
    return master;
}

/* UART0 on a pty; duty records to `duty_fd` (-1: none). Ends at `max_cycles`
   (0: never), on SIGTERM/SIGINT, or when stdin closes or says "q". */
static int run_bridged(FILE *out, int realtime, int duty_fd, uint64_t max_cycles)
{
    char name[128];
    int slave;
    int master = open_bridge_pty(name, sizeof name, &slave);
    if (master < 0)
        return 1;
    fprintf(out, "pty %s\n", name);
    fflush(out);
    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
    double wall_start = wall_seconds();
    uint64_t cycle_start = avr->cycle;
    int failed = 0;
    while (!stop_requested && (max_cycles == 0 || avr->cycle < max_cycles)) {
        uint8_t chunk[512];
        ssize_t got = read(master, chunk, sizeof chunk);
        if (got > 0)
            queue_input(chunk, (size_t)got);
        char command[64];
        ssize_t c = read(STDIN_FILENO, command, sizeof command);
        if (c == 0 || (c > 0 && command[0] == 'q'))
            break;
        if (c > 0 && command[0] == 's')
            print_stats(out);
        uint64_t target = avr->cycle + BRIDGE_STEP_CYCLES;
        if (max_cycles && target > max_cycles)
            target = max_cycles;
        if (run_until(target) < 0) {
            failed = 1;
            break;
        }
        if (uart_out.length) {
            write_all(master, uart_out.data, uart_out.length);
            uart_out.length = 0;
        }
        eeprom_sync();
        if (duty_out.length && duty_fd >= 0) {
            write_all(duty_fd, duty_out.data, duty_out.length);
        }
        duty_out.length = 0;
        if (realtime) {
            /* ahead of the wall clock: wait, but wake at once for host bytes (they enter at the simulated now) */
            double ahead = (double)(avr->cycle - cycle_start) / CPU_FREQUENCY - (wall_seconds() - wall_start);
            if (ahead > BRIDGE_MAX_AHEAD_S) {
                struct pollfd host = {master, POLLIN, 0};
                struct timespec ts = {0, (long)(ahead * 1e9)};
                ppoll(&host, 1, &ts, NULL);
            }
        }
    }
    print_stats(out);
    close(master);
    close(slave);
    return failed;
}

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

int main(int argc, char **argv)
{
    const char *mode = "realtime", *elf = NULL;
    int duty_fd = -1;
    uint64_t max_cycles = 0;
    unsigned long baud = UART_BAUD;
    for (int i = 1; i < argc; ++i) {
        if (!strcmp(argv[i], "--mode") && i + 1 < argc)
            mode = argv[++i];
        else if (!strcmp(argv[i], "--duty-fd") && i + 1 < argc)
            duty_fd = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--cycles") && i + 1 < argc)
            max_cycles = strtoull(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "--baud") && i + 1 < argc)
            baud = strtoul(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "--eeprom") && i + 1 < argc)
            eeprom_path = argv[++i];
        else if (argv[i][0] != '-' && !elf)
            elf = argv[i];
        else {
            fprintf(stderr, "usage: %s [--mode free|realtime|lockstep] [--duty-fd FD] [--cycles N] [--baud B] "
                            "[--eeprom FILE] FIRMWARE.elf\n", argv[0]);
            return 2;
        }
    }
    if (!elf || (strcmp(mode, "free") && strcmp(mode, "realtime") && strcmp(mode, "lockstep"))) {
        fprintf(stderr, "cellbot-avr-harness: give a firmware ELF and --mode free, realtime or lockstep\n");
        return 2;
    }
    /* simavr prints to stdout (UART set-up, core messages): keep stdout for our
       protocol and send everything else to stderr */
    int protocol_fd = dup(STDOUT_FILENO);
    dup2(STDERR_FILENO, STDOUT_FILENO);
    FILE *out = fdopen(protocol_fd, "w");

    elf_firmware_t firmware;
    memset(&firmware, 0, sizeof firmware);
    if (elf_read_firmware(elf, &firmware) != 0) {
        fprintf(stderr, "cellbot-avr-harness: cannot read firmware %s (build it with `make firmware`)\n", elf);
        return 1;
    }
    firmware.frequency = CPU_FREQUENCY;
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr || avr_init(avr) != 0) {
        fprintf(stderr, "cellbot-avr-harness: simavr has no atmega2560\n");
        return 1;
    }
    avr_load_firmware(avr, &firmware);
    if (eeprom_path && eeprom_load() != 0) {
        fprintf(stderr, "cellbot-avr-harness: cannot read %s (%s)\n", eeprom_path, strerror(errno));
        return 1;
    }
    avr->frequency = CPU_FREQUENCY;
    avr->sleep = sleep_hook;
    avr->log = 0;
    keep_extint_lenient();
    uint32_t uart_flags = 0; /* no stdio echo, no usleep when polling */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &uart_flags);
    uart_input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_output, NULL);
    watch_isr(VECTOR_SYNTHESIS, &stats_synthesis);
    watch_isr(VECTOR_UART_RX, &stats_rx);
    watch_isr(VECTOR_UART_UDRE, &stats_udre);
    load_pin_map();
    cycles_per_byte = CPU_FREQUENCY * 11 / baud;
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);

    if (!strcmp(mode, "lockstep"))
        return run_lockstep(out);
    return run_bridged(out, !strcmp(mode, "realtime"), duty_fd, max_cycles);
}
