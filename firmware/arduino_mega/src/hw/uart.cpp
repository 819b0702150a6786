#include "hw/uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>

RxQueue uart_rx;
TxQueue uart_tx;

static_assert(CPU_HZ % (8UL * UART_BAUD) == 0, "UART_BAUD must be exact at CPU_HZ with U2X");

void uart_init()
{
    /* U2X before UBRR: simavr derives the byte time when UBRR is written */
    UCSR0A = _BV(U2X0);
    UBRR0 = UART_UBRR;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXCIE0) | _BV(RXEN0) | _BV(TXEN0);
}

void uart_kick()
{
    if (!uart_tx.empty())
        UCSR0B |= _BV(UDRIE0);
}

ISR(USART0_RX_vect)
{
    uart_rx.push(UDR0); /* a full queue drops the byte; the frame then fails its CRC and is counted */
}

ISR(USART0_UDRE_vect)
{
    uint8_t byte;
    if (uart_tx.pop(byte))
        UDR0 = byte;
    else
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
}
