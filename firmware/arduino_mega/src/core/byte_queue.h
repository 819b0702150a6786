/* Single-producer single-consumer byte ring between an interrupt and the main
   loop (UART RX: ISR -> loop; TX: loop -> ISR). Indices are 8-bit so reading
   and writing them is atomic on the AVR; one side only ever writes `head_`,
   the other only `tail_`. */
#ifndef CELLBOT_BYTE_QUEUE_H
#define CELLBOT_BYTE_QUEUE_H

#include <stdint.h>

#include "core/barrier.h"

template <uint16_t Size>
class ByteQueue {
    static_assert(Size >= 2 && Size <= 256 && (Size & (Size - 1)) == 0, "Size: a power of two <= 256");

public:
    ByteQueue() : head_(0), tail_(0) {}

    /* Producer side. False (byte dropped) when full. */
    bool push(uint8_t byte)
    {
        uint8_t head = head_;
        uint8_t next = (uint8_t)((head + 1) & (Size - 1));
        if (next == tail_)
            return false;
        data_[head] = byte;
        CELLBOT_BARRIER();
        head_ = next;
        return true;
    }

    /* Consumer side. False when empty. */
    bool pop(uint8_t &byte)
    {
        uint8_t tail = tail_;
        if (tail == head_)
            return false;
        byte = data_[tail];
        CELLBOT_BARRIER();
        tail_ = (uint8_t)((tail + 1) & (Size - 1));
        return true;
    }

    bool empty() const { return head_ == tail_; }

    /* Bytes that can be pushed now (the producer's view). */
    uint16_t free_space() const { return (uint16_t)((tail_ - head_ - 1) & (Size - 1)); }

private:
    volatile uint8_t head_;
    volatile uint8_t tail_;
    uint8_t data_[Size];
};

#endif
