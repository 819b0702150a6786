/* USART0 at UART_BAUD (8N1, U2X): the receive interrupt only pushes each byte
   into a ring buffer (decoding happens in the main loop); transmission drains
   the driver's TX queue from the data-register-empty interrupt. */
#ifndef CELLBOT_UART_H
#define CELLBOT_UART_H

#include "core/byte_queue.h"
#include "core/driver.h"

typedef ByteQueue<UART_RX_QUEUE_BYTES> RxQueue;

extern RxQueue uart_rx;
extern TxQueue uart_tx;

void uart_init();

/* Start the transmitter if the TX queue holds bytes. */
void uart_kick();

#endif
