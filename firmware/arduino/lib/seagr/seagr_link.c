/* seagr_link.c: receive and count frames, send frames, answer each command once and re-answer duplicates. */
#include "seagr_link.h"
#include "seagr_hal.h"       /* hal_serial_read, hal_serial_write */
#include "seagr_protocol.h"  /* SEAGR_MSG_ACK, SEAGR_MSG_NACK */
#include "seagr_util.h"      /* seagr_sat_inc */

/* Reset the receiver, the duplicate memory and the counters. */
void seagr_link_init(seagr_link_t *l)
{
    *l = (seagr_link_t){0};
    seagr_rx_init(&l->rx);
    l->last_answer = SEAGR_ANSWER_NONE;
    l->held_answer = SEAGR_ANSWER_NONE;
}

/* Read waiting bytes (at most *budget); true when an intact frame is in l->frame. */
bool seagr_link_poll(seagr_link_t *l, uint8_t *budget)
{
    while (*budget > 0u && SEAGR_LINK_TXQ_BYTES - l->txq_len >= SEAGR_LINK_RX_RESERVE) {
        int16_t byte = hal_serial_read();
        if (byte < 0) {
            return false;
        }
        (*budget)--;
        switch (seagr_rx_feed(&l->rx, (uint8_t)byte, &l->frame)) {
        case SEAGR_RX_FRAME: return true;
        case SEAGR_RX_OVERSIZE: seagr_sat_inc(&l->rx_oversize); break;
        case SEAGR_RX_COBS: seagr_sat_inc(&l->rx_cobs_errors); break;
        case SEAGR_RX_SHORT: seagr_sat_inc(&l->rx_short); break;
        case SEAGR_RX_CRC: seagr_sat_inc(&l->rx_crc_errors); break;
        case SEAGR_RX_NONE: break;
        default: break;
        }
    }
    return false;
}

/* Index i places after a queue position, wrapped without a division (slow on the AVR). */
static uint8_t txq_wrap(unsigned at)
{
    return (uint8_t)(at >= SEAGR_LINK_TXQ_BYTES ? at - SEAGR_LINK_TXQ_BYTES : at);
}

/* Byte i of the transmit queue. */
static uint8_t *txq_at(seagr_link_t *l, uint8_t i)
{
    return &l->txq[txq_wrap((unsigned)l->txq_head + i)];
}

/* Pass queued frames, oldest first, to the UART while it takes them whole. */
void seagr_link_flush(seagr_link_t *l)
{
    while (l->txq_len > 0u) {
        uint8_t wire[SEAGR_MAX_WIRE_BYTES];
        uint8_t n = *txq_at(l, 0);
        for (uint8_t i = 0; i < n; i++) {
            wire[i] = *txq_at(l, (uint8_t)(i + 1u));
        }
        if (!hal_serial_write(wire, n)) {
            return;
        }
        l->txq_head = txq_wrap((unsigned)l->txq_head + n + 1u);
        l->txq_len = (uint8_t)((unsigned)l->txq_len - n - 1u);
    }
}

/* Queue one firmware frame and pass whole frames on to the UART; tx_dropped when full. */
void seagr_link_send(seagr_link_t *l, uint8_t msg_id, const uint8_t *payload, uint8_t len)
{
    uint8_t wire[SEAGR_MAX_WIRE_BYTES];
    uint8_t n = seagr_frame_encode(msg_id, l->tx_seq, payload, len, wire);
    if (n == 0u || SEAGR_LINK_TXQ_BYTES - l->txq_len < n + 1u) {
        seagr_sat_inc(&l->tx_dropped);
        return;
    }
    *txq_at(l, l->txq_len) = n;
    for (uint8_t i = 0; i < n; i++) {
        *txq_at(l, (uint8_t)(l->txq_len + 1u + i)) = wire[i];
    }
    l->txq_len = (uint8_t)((unsigned)l->txq_len + n + 1u);
    l->tx_seq++;
    seagr_link_flush(l);
}

/* Send ACK (reason 0) or NACK(reason) for (seq, msg_id). */
static void send_answer(seagr_link_t *l, uint8_t seq, uint8_t msg_id, uint8_t reason)
{
    uint8_t p[SEAGR_MSG_NACK_LEN];
    if (reason == 0u) {
        seagr_ack_msg_t a = {seq, msg_id};
        seagr_link_send(l, SEAGR_MSG_ACK, p, seagr_ack_pack(&a, p));
    } else {
        seagr_nack_msg_t n = {seq, msg_id, reason};
        seagr_sat_inc(&l->nacks_sent);
        seagr_link_send(l, SEAGR_MSG_NACK, p, seagr_nack_pack(&n, p));
    }
}

/* True (and counted) when l->frame repeats the last or the held command; re-answers it. */
bool seagr_link_duplicate(seagr_link_t *l)
{
    const seagr_frame_t *f = &l->frame;
    if (l->last_answer != SEAGR_ANSWER_NONE && f->seq == l->last_seq && f->msg_id == l->last_msg) {
        seagr_sat_inc(&l->duplicates);
        send_answer(l, l->last_seq, l->last_msg, l->last_answer);
        return true;
    }
    if (l->held_answer != SEAGR_ANSWER_NONE && f->seq == l->held_seq && f->msg_id == l->held_msg) {
        seagr_sat_inc(&l->duplicates);
        if (l->held_answer != SEAGR_ANSWER_PENDING) {
            send_answer(l, l->held_seq, l->held_msg, l->held_answer);
        }
        return true;
    }
    return false;
}

/* Answer l->frame: reason 0 = ACK, else NACK(reason); SEAGR_ANSWER_PENDING holds it for a late answer. */
void seagr_link_answer(seagr_link_t *l, uint8_t reason)
{
    if (reason == SEAGR_ANSWER_PENDING) {
        l->held_seq = l->frame.seq;
        l->held_msg = l->frame.msg_id;
        l->held_answer = SEAGR_ANSWER_PENDING;
        return;
    }
    if (l->held_answer != SEAGR_ANSWER_PENDING) {
        l->held_answer = SEAGR_ANSWER_NONE; /* another command after the late answer: forget the held one */
    }
    l->last_seq = l->frame.seq;
    l->last_msg = l->frame.msg_id;
    l->last_answer = reason;
    send_answer(l, l->frame.seq, l->frame.msg_id, reason);
}

/* Send the late answer of the held command now. */
void seagr_link_answer_late(seagr_link_t *l, uint8_t reason)
{
    l->held_answer = reason;
    send_answer(l, l->held_seq, l->held_msg, reason);
}

/* Forget the last command (HELLO_REQ: a restarted host may reuse any seq). */
void seagr_link_forget(seagr_link_t *l)
{
    l->last_answer = SEAGR_ANSWER_NONE;
    if (l->held_answer != SEAGR_ANSWER_PENDING) {
        l->held_answer = SEAGR_ANSWER_NONE;
    }
}
