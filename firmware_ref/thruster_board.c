/* thruster_board.c: see thruster_board.h. No libc. */
#include "thruster_board.h"

uint8_t hgnc_crc8(const uint8_t *data, uint32_t len, uint8_t init) {
    uint8_t crc = init;
    uint32_t i;
    int bit;
    for (i = 0; i < len; ++i) {
        crc ^= data[i];
        for (bit = 0; bit < 8; ++bit) {
            crc = (uint8_t)((crc & 0x80u) ? (((unsigned)crc << 1) ^ 0x1Du) : ((unsigned)crc << 1));
        }
    }
    return (uint8_t)(crc ^ 0xFFu);
}

uint8_t hgnc_frame_crc(uint32_t id, const uint8_t payload[7]) {
    uint8_t buf[9];
    int i;
    buf[0] = (uint8_t)(id & 0xFFu);
    buf[1] = (uint8_t)((id >> 8) & 0x07u);
    for (i = 0; i < 7; ++i) buf[2 + i] = payload[i];
    return hgnc_crc8(buf, 9, 0xFFu);
}

static void apply(hgnc_board_t *b) { b->hal.set_outputs(b->outputs, b->hal.user); }

static void all_off(hgnc_board_t *b) {
    int i;
    for (i = 0; i < HGNC_NUM_OUTPUTS; ++i) b->outputs[i] = 0.0f;
    b->live = 0;
    apply(b);
}

void hgnc_board_init(hgnc_board_t *b, const hgnc_board_hal_t *hal) {
    int i;
    b->hal = *hal;
    for (i = 0; i < 3; ++i) b->have_seq[i] = b->last_seq[i] = 0;
    for (i = 0; i < HGNC_NUM_OUTPUTS; ++i) b->expiry_ms[i] = 0;
    b->live = 0;
    b->state = HGNC_BOARD_SAFE;
    b->rejected = b->expired = b->counter = b->fault_mask = 0;
    all_off(b);
}

static int reject(hgnc_board_t *b) {
    b->rejected++;
    b->state = HGNC_BOARD_REJECTED;
    all_off(b);
    return HGNC_FRAME_REJECTED;
}

int hgnc_board_on_frame(hgnc_board_t *b, uint32_t id, const uint8_t *data, uint8_t len) {
    uint8_t mode, seq, ttl;
    int i, base, count;
    uint32_t now;
    if (id & HGNC_CAN_EFF_FLAG) return HGNC_FRAME_IGNORED; /* an extended id is never ours */
    if (id != HGNC_ID_THRUSTER_CMD) return HGNC_FRAME_IGNORED;
    if (len != 8 || data == 0) return reject(b);
    if (hgnc_frame_crc(id, data) != data[7]) return reject(b);
    mode = data[0];
    seq = data[1];
    ttl = data[2];
    if (mode > 2 || ttl == 0) return reject(b);
    if (mode == 0 && (data[4] | data[5] | data[6])) return reject(b);
    if (b->have_seq[mode] && b->live) { /* while commanded: only newer frames (no duplicates, no reordering) */
        uint8_t ahead = (uint8_t)(seq - b->last_seq[mode]);
        if (ahead == 0 || ahead >= 128) return reject(b); /* replayed or older */
    }
    b->have_seq[mode] = 1;
    b->last_seq[mode] = seq;
    base = mode == 2 ? 4 : 0;
    count = mode == 0 ? 8 : 4;
    now = b->hal.now_ms(b->hal.user);
    for (i = 0; i < count; ++i) {
        b->outputs[base + i] = mode == 0 ? ((data[3] >> i) & 1u ? 1.0f : 0.0f) : (float)data[3 + i] / 255.0f;
        b->expiry_ms[base + i] = now + (uint32_t)ttl * 10u;
        b->live |= (uint8_t)(1u << (base + i));
    }
    b->state = HGNC_BOARD_ACTIVE;
    apply(b);
    return HGNC_FRAME_ACCEPTED;
}

void hgnc_board_tick(hgnc_board_t *b) {
    uint32_t now = b->hal.now_ms(b->hal.user);
    int i, lapsed = 0;
    if (b->state != HGNC_BOARD_ACTIVE) return;
    for (i = 0; i < HGNC_NUM_OUTPUTS; ++i) {
        if ((b->live >> i) & 1u && (int32_t)(now - b->expiry_ms[i]) >= 0) {
            b->outputs[i] = 0.0f;
            b->live &= (uint8_t)~(1u << i);
            lapsed = 1;
        }
    }
    if (lapsed) {
        b->expired++;
        if (!b->live) b->state = HGNC_BOARD_EXPIRED;
        apply(b);
    }
}

void hgnc_board_status_frame(hgnc_board_t *b, uint8_t out[8]) {
    uint8_t mask = 0;
    int i;
    b->counter++;
    for (i = 0; i < HGNC_NUM_OUTPUTS; ++i) {
        if (b->outputs[i] > 0.0f) mask |= (uint8_t)(1u << i);
    }
    out[0] = mask;
    out[1] = b->have_seq[0] ? b->last_seq[0] : (b->have_seq[1] ? b->last_seq[1] : b->last_seq[2]);
    out[2] = b->state;
    out[3] = b->rejected;
    out[4] = b->expired;
    out[5] = b->fault_mask;
    out[6] = b->counter;
    out[7] = hgnc_frame_crc(HGNC_ID_BOARD_STATUS, out);
}
